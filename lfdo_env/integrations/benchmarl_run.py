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
exit status 2; so does a task config lfdo_env refuses (``task.test_seeds=nope``, an
unknown ``+task.x``, a bad ``task.options`` entry): ``lfdo-benchmarl: error: lfdo/train:
test_seeds: ...``, the task and the field, instead of hydra's traceback (BenchMARL's
printout of the loaded config comes first, on stdout, as from ``benchmarl.run``).
"""

from __future__ import annotations

import sys

from ..errors import ConfigError

CONF = "pkg://lfdo_env.integrations.benchmarl_conf"


def main(argv=None) -> None:
    try:
        import benchmarl.run as run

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
    load = run.load_experiment_from_hydra  # what hydra_experiment calls, by module global

    def load_checked(cfg, task_name):
        try:
            return load(cfg, task_name=task_name)
        except ConfigError as exc:  # our task's (or env's) check: one line, not hydra's
            print(f"lfdo-benchmarl: error: {task_name}: {exc}", file=sys.stderr)
            raise SystemExit(2) from None  # not an Exception: hydra lets it through

    run.load_experiment_from_hydra = load_checked
    try:
        run.hydra_experiment()
    finally:
        run.load_experiment_from_hydra = load


if __name__ == "__main__":
    main()
