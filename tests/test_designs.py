"""Each classical design is declared once (lfdo_env.classical.TABLE) and read from there by
the registry, the tuner and the sweep; and importing lfdo_env reads none of the data
shipped under baselines/models/ (the registry's tuned entries are built on first use)."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

import lfdo_env as L
from lfdo_env import classical, registry, shipped
from lfdo_env.baselines import sweep, tuning
from lfdo_env.envs import policies

ROOT = Path(__file__).resolve().parents[1]


# -- one declaration per design --------------------------------------------------------------
def test_the_tables_of_designs_are_derived_from_the_one_declaration():
    names = tuple(d.name for d in classical.TABLE)
    assert classical.DESIGNS == names and len(set(names)) == len(names)
    assert classical.DEFAULTS == {d.name: d.defaults for d in classical.TABLE}
    assert tuning.DESIGNS == ("reference",) + names
    assert tuple(sweep.TRIALS) == ("reference",) + names
    assert sweep.DEFAULT_EVALUATED[3:] == tuple(f"{n}-tuned" for n in names)
    for d in classical.TABLE:
        assert sweep.TRIALS[d.name] == d.trials
        entry = L.get_policy(d.name)
        assert (entry.kind, entry.summary, entry.controller, entry.evaluate) == \
            ("classical", d.summary, d.controller, False)
        for order in (1, 2):
            assert tuning.SPACES[(d.name, order)] is d.space[order]
            assert tuning.paper_params(d.name, order) == d.start[order]
            # the tuner's first point is the registry entry's untuned defaults, with the
            # leader observers at the paper's 1 (what the shipped fronts start from)
            own = {g: v for g, v in d.start[order].items() if g not in classical.LEADER_GAINS}
            assert d.from_point(order, own) == d.defaults[order]
            assert set(d.space[order]) == set(d.start[order])
            assert set(classical.LEADER_GAINS) <= set(d.space[order])


@pytest.mark.parametrize("design", classical.DESIGNS)
def test_a_designs_registry_entry_and_tuner_point_give_its_declared_gains(design):
    if design == "lqr":
        pytest.importorskip("control", reason="LQR needs python-control (the classical extra)")
    d = classical.get_design(design)
    for order in (1, 2):
        opts = classical.design_options(design, order)
        assert opts == d.gains(order, dict(d.defaults[order]))
        assert opts["controller"] == d.controller
        assert L.get_policy(design).options(order) == opts
        assert registry.controller_options(design, order) == (
            d.controller, {k: v for k, v in opts.items() if k != "controller"})
        assert tuning.options(design, order, d.start[order]) == \
            {**opts, "tau": 1.0, "f0_rate": 1.0}
    with pytest.raises(L.ConfigError, match=r"^design: unknown 'pid'; expected one of \["):
        classical.get_design("pid")
    with pytest.raises(L.ConfigError, match=r"^design: unknown 'pid'; expected one of "
                                            r"\['reference'"):
        tuning.options("pid", 2, {})


def test_tuned_entries_are_described_by_their_designs_label():
    """A tuned entry's summary names its design by the declaration's label."""
    tuned = classical.tuned_policies(check=False)
    for name, e in tuned.items():
        if name == "reference-tuned":
            continue
        label = registry.REFERENCE_LABEL if e["design"] == "reference" else \
            classical.get_design(e["design"]).label
        entry = L.get_policy(name)
        assert entry.summary.startswith(f"{label} tuned on {e['family']} dev seeds, ")
        assert entry.controller == ("reference" if e["design"] == "reference"
                                    else classical.get_design(e["design"]).controller)
    assert {e["design"] for e in tuned.values()} >= {"reference", *classical.DESIGNS}


# -- nothing read at import ------------------------------------------------------------------
OPENS = textwrap.dedent("""
    import json, sys
    opened = []
    sys.addaudithook(lambda event, args: opened.append(str(args[0]))
                     if event == "open" else None)
    import lfdo_env
    from lfdo_env import shipped
    from lfdo_env.checkpoints import SHIPPED
    from lfdo_env.envs import policies

    models = str(shipped.models_dir())
    def shipped_opened():
        return [p for p in opened if p.startswith(models) or "baselines/models" in p
                or p.endswith(("classical-tuned.json", "reference-tuned.json"))]

    at_import = shipped_opened()
    learned = lfdo_env.policy_names(("learned",))
    after_learned = shipped_opened()
    names = policies.CLASSICAL
    print(json.dumps({"at_import": at_import, "after_learned": after_learned,
                      "after_first_use": shipped_opened(), "shipped": list(SHIPPED),
                      "learned": learned, "classical": list(names)}))
""")


def test_importing_lfdo_env_reads_no_shipped_file():
    res = subprocess.run([sys.executable, "-c", OPENS], cwd=ROOT, capture_output=True,
                         text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-3000:]
    out = json.loads(res.stdout.strip().splitlines()[-1])
    assert out["at_import"] == []
    # the learned entries (checkpoints.SHIPPED) are built-in: no file for them either
    assert out["after_learned"] == [] and out["shipped"] == out["learned"]
    # the first use of the table reads classical-tuned.json: the hook sees that open
    tuned = str(shipped.classical_tuned_path())
    assert tuned in out["after_first_use"]
    assert set(out["classical"]) >= set(classical.tuned_policies()) - {"reference-tuned"}


def test_classical_is_computed_from_the_registry_when_asked_for():
    assert policies.CLASSICAL == policies.classical_names() == \
        tuple(L.policy_names(policies.CLASSICAL_KINDS))
    assert {"reference", "reference-tuned", *classical.DESIGNS} <= set(policies.CLASSICAL)
    assert "CLASSICAL" not in vars(policies)  # not a constant frozen at import
    with pytest.raises(AttributeError, match="has no attribute 'NOPE'"):
        policies.NOPE  # noqa: B018
