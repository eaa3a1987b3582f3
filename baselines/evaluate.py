"""Baseline evaluation (``lfdo-eval``): the paper's controller (at the paper's and at tuned
gains), its ablations and learned residuals, side by side on the paper's scenarios and on
held-out scenario families, with rliable intervals and the classical controller's
effort/error Pareto front.

The code lives in :mod:`lfdo_env.baselines.evaluation`, one module per concept (jobs,
policies, metrics, rollout, schedule, stats, pareto, output, cli; see its docstring and
:mod:`~lfdo_env.baselines.evaluation.cli` for the command line). This module keeps the
names that scripts import from it and the console entry point, :func:`main`.
"""

from __future__ import annotations

import sys

from lfdo_env.checkpoints import SHIPPED  # noqa: F401  (imported from here before the split)
from lfdo_env.metrics import (  # lfdo-eval's per-episode metrics, in the library since issue 28
    METRIC_COLUMNS,
    EpisodeRecorder,
    effort,
    episode_metrics,
    error_curve,
    rms_error,
    tracking_effort,
)

from .evaluation.cli import build_parser, check_out, evaluate, main, parse_args, plan, validate
from .evaluation.jobs import (
    COLUMNS,
    CORE_POLICIES,
    DEFAULT_POLICIES,
    DEFAULT_SCENARIOS,
    FAMILIES,
    FIXED,
    MAX_SEEDS,
    ROBUSTNESS,
    SUITES,
    TUNED,
    Job,
    empty_row,
    episode_seed,
    error_row,
    is_learned,
    make_eval_env,
    row_key,
    scenario_order,
)
from .evaluation.output import (
    OUTPUT_DIRS,
    OUTPUT_FILES,
    RowWriter,
    _csv_row,
    _curve_name,
    _load_curves,
    _slug,
    clear_outputs,
    fmt_iqm,
    print_table,
    profile_scores,
    read_rows,
    write_outputs,
)
from .evaluation.pareto import PARETO_COLUMNS, PARETO_KS, pareto_sweep, write_pareto
from .evaluation.policies import (
    _CACHE,
    HEADLINE_BUDGET,
    TUNED_GAINS,
    TUNED_KEYS,
    TUNED_ORDER_KEYS,
    add_policy,
    check_model,
    dev_scores,
    load_policy,
    pipeline_info,
    read_tuned,
    train_seeds,
    tuned_gains,
    tuned_path,
)
from .evaluation.rollout import (
    _episode,
    episode,
    error_rows,
    prepare,
    run_episode,
    run_group,
    run_group_envs,
    window_rows,
)
from .evaluation.schedule import (
    group_jobs,
    import_ray,
    run_all,
    run_jobs,
    warm_up,
)
from .evaluation.stats import (
    BOOTSTRAP_REPS,
    BOOTSTRAP_SEED,
    METRICS,
    POI_BASELINES,
    improvement,
    interval,
    intervals,
    iqm,
    paired,
    poi,
    policies_of,
    score_matrix,
    summarise,
)
from .evaluation.user import UserPolicy, default_baselines, evaluate_policy
from .evaluation.worker import init_worker, safe_episode, safe_group

_error_row = error_row  # the names before the split

if __name__ == "__main__":
    main(sys.argv[1:])
