"""Sizes bounded by what the machine and the coupling can do, each refused with an error
naming the argument: lfdo-train's ``--num-envs``."""

from __future__ import annotations

import pytest

from lfdo_env.envs.batched import MAX_NUM_ENVS
from lfdo_env.errors import ConfigError


@pytest.mark.parametrize("num_envs", [10**7, 10**8])
def test_lfdo_train_names_num_envs_beyond_the_batch_bound(num_envs, tmp_path):
    """10**7 environments passed lfdo-train's own bound (10**7) and their slot seeds
    ``seed + e * N`` reached the sealed test split first: the error named the seed."""
    from lfdo_env.baselines import train_residual as tr

    args = tr.parse_args(["--num-envs", str(num_envs), "--out", str(tmp_path / "run")])
    with pytest.raises(ConfigError, match=rf"^num_envs: expected an integer in \[1, "
                                          rf"{MAX_NUM_ENVS}\], got {num_envs}$"):
        tr.check_args(args)
    assert not (tmp_path / "run").exists()
