"""BenchMARL's plots (performance profile, aggregate scores, sample-efficiency curves) of a
hydra multirun on the lfdo tasks, through BenchMARL's ``eval_results`` (``id-marl-eval``).

``id-marl-eval`` pins pandas 1.4.4, which does not install here; without its own
dependencies it works (in the benchmarl venv):

    pip install --no-deps id-marl-eval
    pip install -c constraints.txt matplotlib seaborn scipy colorcet colorama "pandas<3" \\
        "arch>=5.3.1,<8" "rliable>=1.2"
    lfdo-benchmarl -m task=lfdo/train algorithm=mappo,ippo seed=0,1,2 experiment.loggers=[csv] \\
        hydra.sweep.dir=runs/sweep
    python examples/benchmarl_plots.py runs/sweep --task train --out runs/plots

The experiments' JSON files (``experiment.create_json=True``, BenchMARL's default) are read
from the multirun folder; one PNG per figure goes to ``--out``.
"""

from __future__ import annotations

import argparse
import os


def main(argv=None) -> list:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("multirun", help="the hydra multirun folder (hydra.sweep.dir)")
    p.add_argument("--task", default="train", help="task of the per-task curves (default train)")
    p.add_argument("--out", default=".", help="folder for the PNG files")
    args = p.parse_args(argv)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from benchmarl.eval_results import Plotting, get_raw_dict_from_multirun_folder

    raw = get_raw_dict_from_multirun_folder(multirun_folder=args.multirun)
    processed = Plotting.process_data(raw)
    env_matrix, sample_matrix = Plotting.create_matrices(processed, env_name="lfdo")
    Plotting.performance_profile_figure(environment_comparison_matrix=env_matrix)
    Plotting.aggregate_scores(environment_comparison_matrix=env_matrix)
    Plotting.environemnt_sample_efficiency_curves(sample_effeciency_matrix=sample_matrix)
    Plotting.task_sample_efficiency_curves(processed_data=processed, env="lfdo", task=args.task)
    os.makedirs(args.out, exist_ok=True)
    names = ["performance_profile", "aggregate_scores", "sample_efficiency", "task_curves"]
    paths = []
    for name, num in zip(names, plt.get_fignums(), strict=False):
        path = os.path.join(args.out, f"{name}.png")
        plt.figure(num).savefig(path)
        paths.append(path)
        print(f"wrote {path}")
    return paths


if __name__ == "__main__":
    main()
