"""lfdo_env.plotting and examples/reproduce_paper.py."""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("matplotlib", reason="needs matplotlib (the plot extra)")
pytestmark = pytest.mark.integration

import lfdo_env  # noqa: E402
from lfdo_env import plotting  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _is_png(path: Path) -> bool:
    return path.is_file() and path.stat().st_size > 1000 and path.read_bytes()[:8] == PNG_MAGIC


@pytest.mark.parametrize("scenario, n_axes", [("paper", 8), ("paper-first-order", 6)])
def test_paper_figure_writes_png(tmp_path, scenario, n_axes):
    traj = lfdo_env.simulate(scenario, duration=10.0)
    out = tmp_path / "sub" / f"{scenario}.png"
    fig = plotting.paper_figure(traj, path=out)
    assert _is_png(out)
    assert len(fig.axes) == n_axes
    assert fig.axes[0].get_title(loc="center").startswith("(a)")
    assert "axis" not in fig._suptitle.get_text()


def test_paper_figure_multidim_says_axis(tmp_path):
    traj = lfdo_env.simulate("paper", duration=5.0, dim=2)
    fig = plotting.paper_figure(traj, path=tmp_path / "d2.png", axis=1)
    assert "axis 1" in fig._suptitle.get_text()
    with pytest.raises(ValueError):
        plotting.paper_figure(traj, axis=2)


def test_plot_graph_accepts_graph_scenario_trajectory(tmp_path):
    from matplotlib.figure import Figure

    traj = lfdo_env.simulate("paper", duration=1.0)
    for g in (traj.graph, traj.scenario, traj, lfdo_env.make_graph("complete", 7)):
        fig = Figure()
        ax = fig.add_subplot()
        plotting.plot_graph(ax, g)
        assert ax.get_aspect() == 1.0
    with pytest.raises(TypeError):
        plotting.plot_graph(Figure().add_subplot(), object())


def test_plot_tracking_errors_writes_file(tmp_path):
    traj = lfdo_env.simulate("paper", duration=10.0)
    t = traj.t
    curves = {"reference": (t, traj.tracking_error),
              "reduced curve": (t, np.linalg.norm(traj.tracking_error, axis=(1, 2))),
              "zero": (t, np.zeros_like(t))}
    out = tmp_path / "errors.png"
    fig = plotting.plot_tracking_errors(curves, out, "RMS tracking error")
    assert _is_png(out)
    ax = fig.axes[0]
    assert ax.get_yscale() == "log" and len(ax.get_lines()) == 3
    out2 = tmp_path / "linear.png"
    fig = plotting.plot_tracking_errors(curves, out2, "linear", logy=False)
    assert _is_png(out2) and fig.axes[0].get_yscale() == "linear"
    with pytest.raises(ValueError):
        plotting.plot_tracking_errors({}, tmp_path / "none.png", "empty")
    with pytest.raises(ValueError):
        plotting.plot_tracking_errors({"bad": (t[:-1], traj.tracking_error)}, None, "bad")


def test_import_does_not_need_matplotlib():
    code = ("import sys; import lfdo_env, lfdo_env.plotting; "
            "assert 'matplotlib' not in sys.modules, 'matplotlib imported eagerly'")
    subprocess.run([sys.executable, "-c", code], check=True, cwd=ROOT)


@pytest.mark.parametrize("order", ["1", "2"])
def test_reproduce_paper_example(tmp_path, order):
    out = tmp_path / "tmp" / f"reproduce_{order}.png"
    res = subprocess.run([sys.executable, str(ROOT / "examples" / "reproduce_paper.py"),
                          "--out", str(out), "--order", order, "--duration", "20"],
                         capture_output=True, text=True, cwd=tmp_path, timeout=300)
    assert res.returncode == 0, res.stderr
    assert _is_png(out)
    assert str(out) in res.stdout
    assert "u0 estimate error" in res.stdout and "adaptive gain" in res.stdout
