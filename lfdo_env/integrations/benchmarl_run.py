"""``lfdo-benchmarl``: BenchMARL's hydra entry point (``python -m benchmarl.run``) with the
lfdo tasks, for installs where hydra cannot see the search-path plugin.

    lfdo-benchmarl task=lfdo/heldout algorithm=mappo experiment.loggers=[csv]
    lfdo-benchmarl -m task=lfdo/train algorithm=mappo,ippo seed=0,1

Same arguments and outputs as ``python -m benchmarl.run``. It registers the tasks and
adds ``hydra.searchpath=[pkg://lfdo_env.integrations.benchmarl_conf]`` (unless given).
Needed after a default editable install (``pip install -e``): setuptools' editable finder
hides the ``hydra_plugins`` namespace package from hydra's plugin scan (a regular install,
``--config-settings editable_mode=compat`` or running from the repository root all let
``python -m benchmarl.run`` find the tasks itself).

Without the extra it ends with one line naming it (``pip install 'lfdo_env[benchmarl]'``),
exit status 2.
"""

from __future__ import annotations

import sys

CONF = "pkg://lfdo_env.integrations.benchmarl_conf"


def main(argv=None) -> None:
    try:
        from benchmarl.run import hydra_experiment

        from .benchmarl import register_tasks  # imports benchmarl and torchrl (the extra)
    except ImportError as exc:
        print(f"lfdo-benchmarl: error: {exc.name or 'benchmarl'}: not installed; lfdo-benchmarl "
              f"needs the benchmarl extra: pip install 'lfdo_env[benchmarl]' ({exc})",
              file=sys.stderr)
        raise SystemExit(2) from None

    register_tasks()
    args = list(sys.argv[1:] if argv is None else argv)
    if not any(a.lstrip("+").startswith("hydra.searchpath") for a in args):
        args.append(f"hydra.searchpath=[{CONF}]")
    sys.argv = [sys.argv[0], *args]
    hydra_experiment()


if __name__ == "__main__":
    main()
