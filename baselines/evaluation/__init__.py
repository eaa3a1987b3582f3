"""lfdo-eval's parts, one concept per module (``lfdo_env.baselines.evaluate`` re-exports
them all and holds the console entry point):

- :mod:`.jobs`: the policy and scenario names, ``results.csv``'s columns, :class:`Job`;
- :mod:`.policies`: ``reference-tuned``'s gains and the learned models;
- the metrics, :func:`~lfdo_env.metrics.episode_metrics` (one results.csv row of a
  recorded episode) and :class:`~lfdo_env.metrics.EpisodeRecorder` live in the library,
  :mod:`lfdo_env.metrics`;
- :mod:`.rollout`: one episode, and several in lockstep with batched policy calls;
- :mod:`.schedule`: work units, the process pool / Ray, the parent's warm-up;
- :mod:`.worker`: what a worker runs (its set-up, a work unit with failures as rows);
- :mod:`.stats`: rliable's intervals, the probability of improvement, ``summary.json``;
- :mod:`.pareto`: the classical controller's effort/error front;
- :mod:`.output`: results.csv, summary.json, figures;
- :mod:`.table`: the printed tables (within 100 columns, or ``--wide``), from a summary;
- :mod:`.cli`: lfdo-eval's arguments, their checks and :func:`~.cli.evaluate`.
- :mod:`.user`: :func:`~.user.evaluate_policy`, your own policy (a callable or an SB3
  model) through :func:`~.cli.evaluate`, next to the baselines.
"""
