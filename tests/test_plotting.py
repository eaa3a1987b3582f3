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


# -- the comparison figures (lfdo-eval's iqm_ci, performance_profile, pareto, summary; ---
# lfdo-train's training_curve): readable at their size, from small synthetic data
SCENS = ["paper", "paper-first-order", "heldout", "ood-large"]


def _png_size(path: Path) -> tuple:
    """``(width, height)`` in pixels from a PNG's header."""
    head = path.read_bytes()[:24]
    assert head[:8] == PNG_MAGIC
    return int.from_bytes(head[16:20], "big"), int.from_bytes(head[20:24], "big")


def _names(n: int) -> list:
    return [f"residual-ppo-robust-lqr-{i}" if i % 2 else f"pol-{i}" for i in range(n)]


def _summary(n: int, seed: int = 0) -> dict:
    """lfdo-eval's summary cells for ``n`` policies on SCENS; on ``paper`` every other
    policy has one score (a zero-width interval, as a deterministic controller there)."""
    rng = np.random.default_rng(seed)
    out = {}
    for i, p in enumerate(_names(n)):
        out[p] = {}
        for s in SCENS:
            c = float(10 ** rng.uniform(-1.0, 2.0))
            w = 0.0 if s == "paper" and i % 2 == 0 else 0.3 * c
            cells = {m: {"iqm": c * f, "ci_low": (c - w / 3) * f, "ci_high": (c + w) * f,
                         "mean": c * f, "std": 0.2 * c * f}
                     for m, f in (("rms_error", 1.0), ("effort", 1e5), ("tracking_effort", 1e3),
                                  ("peak_u_transient", 10.0))}
            out[p][s] = cells
    return out


def _sweep(seed: int = 0) -> list:
    rng = np.random.default_rng(seed)
    rows = []
    for s in SCENS:
        for front in ("k-sweep", "reference", "adrc", "lqr", "family"):
            for _ in range(6):
                e = float(10 ** rng.uniform(4.0, 6.0))
                rows.append({"scenario": s, "front": front, "policy": "x", "rms_error": 1e5 / e,
                             "effort": e, "tracking_effort": e / 100, "peak_u": e / 1e4,
                             "peak_u_transient": e / 1e4, "diverged": 0})
    return rows


def _scores(n: int, seed: int = 0) -> dict:
    """Performance-profile scores: the even policies deterministic (one run), the odd three
    training seeds, 30 episodes each."""
    rng = np.random.default_rng(seed)
    return {p: 10 ** rng.normal(0.0, 0.4, (1 if i % 2 == 0 else 3, 30))
            for i, p in enumerate(_names(n))}


def _in_view(axis) -> list:
    """The major tick labels of ``axis`` drawn (in view), after a draw."""
    lo, hi = sorted(axis.get_view_interval())
    return [t.label1 for t in axis.get_major_ticks()
            if lo - 1e-12 * abs(lo) <= t.get_loc() <= hi + 1e-12 * abs(hi)]


def _labels(axis) -> list:
    return [t.get_text() for t in _in_view(axis) if t.get_visible() and t.get_text()]


def _texts(fig) -> list:
    """``(label, window extent)`` of every visible, non-empty text the figure draws: titles,
    axis labels, the tick labels in view, figure texts, the legends' texts."""
    fig.canvas.draw()
    r = fig.canvas.get_renderer()
    found, seen = [], set()

    def add(t, what):
        if t is not None and id(t) not in seen and t.get_visible() and t.get_text().strip():
            seen.add(id(t))
            found.append((f"{what}: {t.get_text()!r}", t.get_window_extent(r)))

    for k, ax in enumerate(fig.axes):
        for t in (ax.title, ax._left_title, ax._right_title, ax.xaxis.label, ax.yaxis.label):
            add(t, f"axes {k}")
        for axis in (ax.xaxis, ax.yaxis):
            for label in _in_view(axis):
                add(label, f"axes {k} tick")
        for t in ax.texts:
            add(t, f"axes {k} text")
    for t in fig.texts + [fig._suptitle, fig._supxlabel, fig._supylabel]:
        add(t, "figure")
    for leg in fig.legends + [ax.get_legend() for ax in fig.axes if ax.get_legend()]:
        for t in leg.get_texts():
            add(t, "legend")
    return found


def _overlaps(fig, tol: float = 0.5) -> list:
    """The pairs of drawn texts whose boxes overlap by more than ``tol`` pixels both ways."""
    boxes = _texts(fig)
    bad = []
    for i, (a, ba) in enumerate(boxes):
        for b, bb in boxes[i + 1:]:
            w = min(ba.x1, bb.x1) - max(ba.x0, bb.x0)
            h = min(ba.y1, bb.y1) - max(ba.y0, bb.y0)
            if w > tol and h > tol:
                bad.append((a, b))
    return bad


def _legend_outside(fig) -> None:
    """Every legend is the figure's and overlaps no axes."""
    fig.canvas.draw()
    r = fig.canvas.get_renderer()
    assert [ax for ax in fig.axes if ax.get_legend() is not None] == []
    assert len(fig.legends) == 1
    lb = fig.legends[0].get_window_extent(r)
    for ax in fig.axes:
        ab = ax.get_window_extent(r)
        w = min(lb.x1, ab.x1) - max(lb.x0, ab.x0)
        h = min(lb.y1, ab.y1) - max(lb.y0, ab.y0)
        assert not (w > 0 and h > 0), f"the legend overlaps the axes {ax.get_title()!r}"


def _readable(fig, path) -> tuple:
    """The checks every figure passes: a PNG written at ``path``, no two texts overlapping,
    no font under 8 pt, its one legend outside the axes; returns the PNG's (width, height)."""
    assert _is_png(path)
    assert _overlaps(fig) == []
    assert _min_font(fig) >= 8
    _legend_outside(fig)
    return _png_size(path)


def _min_font(fig) -> float:
    fig.canvas.draw()
    sizes = [t.get_fontsize() for t in fig.findobj(lambda a: hasattr(a, "get_fontsize"))
             if t.get_visible() and getattr(t, "get_text", lambda: "")().strip()]
    return min(sizes)


def _plain_numbers(labels) -> bool:
    import re

    return all(re.fullmatch(r"\d+(\.\d+)?", s) for s in labels)


def test_interval_figure_is_sized_for_its_rows_and_draws_every_point(tmp_path):
    from matplotlib.patches import Rectangle

    heights = {}
    for n in (2, 12):
        path = tmp_path / f"iqm_ci_{n}.png"
        fig = plotting.interval_figure(_summary(n), SCENS, path)
        heights[n] = _readable(fig, path)[1]
        panels = {ax.get_title(): ax for ax in fig.axes}
        assert list(panels) == SCENS
        names = _names(n)
        for s, ax in panels.items():
            dots = {(float(x), float(y)) for ln in ax.get_lines() if ln.get_marker() == "o"
                    for x, y in zip(ln.get_xdata(), ln.get_ydata(), strict=True)}
            bars = [b for b in ax.patches if isinstance(b, Rectangle) and b.get_width() > 0]
            for i, p in enumerate(names):  # the IQM of every cell is drawn where it is
                iqm = _summary(n)[p][s]["rms_error"]["iqm"]
                assert any(abs(x - iqm) <= 1e-9 * iqm and y == i for x, y in dots), (s, p)
            # a zero-width interval (paper, even policies) has its dot and no bar
            want = n // 2 if s == "paper" else n
            assert len(bars) == want, s
            assert ax.get_xscale() == "log"
            assert _plain_numbers(_labels(ax.xaxis))
        ax0 = fig.axes[0]
        assert [t.get_text() for t in ax0.get_yticklabels()] == names
    # two rows of panels, 0.28 in (42 px) per policy in each; 2.6 in (390 px) at least
    assert heights[12] >= 2 * 12 * 0.28 * 150 > heights[2] >= 2 * 2.6 * 150
    with pytest.raises(ValueError):
        plotting.interval_figure({}, SCENS, tmp_path / "none.png")


def test_performance_profile_draws_its_bands_with_plain_ticks(tmp_path):
    pytest.importorskip("rliable", reason="needs rliable (the eval extra)")
    from matplotlib.collections import PolyCollection

    heights = {}
    for n in (2, 16):
        path = tmp_path / f"profile_{n}.png"
        fig = plotting.performance_profile_figure(_scores(n), path, reps=100)
        heights[n] = _readable(fig, path)[1]
        (ax,) = fig.axes
        bands = [c for c in ax.collections if isinstance(c, PolyCollection)]
        assert len(bands) == n  # a band per policy, with an area: a deterministic
        for band in bands:  # controller (one run) too (the episodes are resampled)
            x, y = band.get_paths()[0].vertices.T  # on the log tau axis, as drawn
            lx = np.log10(x)
            area = 0.5 * abs(np.dot(lx, np.roll(y, 1)) - np.dot(y, np.roll(lx, 1)))
            assert area > 0.02 * np.ptp(lx)  # more than 2% wide on average
        labels = _labels(ax.xaxis)
        assert len(labels) >= 3 and _plain_numbers(labels), labels
        assert ax.xaxis.get_offset_text().get_text() == ""
    assert heights[16] > heights[2]
    # the bands are the same on every call (seeded), and numpy's global stream is left alone
    state = np.random.get_state()[1].copy()
    taus = np.geomspace(0.1, 10, 20)
    a = plotting.profile_bands(_scores(3), taus, reps=50)
    b = plotting.profile_bands(_scores(3), taus, reps=50)
    assert np.array_equal(np.random.get_state()[1], state)
    for p in a[1]:
        assert np.array_equal(a[1][p], b[1][p])


def test_pareto_figure_has_one_legend_outside_the_panels(tmp_path):
    path = tmp_path / "pareto.png"
    summary = _summary(12)
    scens = SCENS[1:3]
    points = {s: {p: summary[p][s] for p in summary} for s in scens}
    fig = plotting.pareto_figure([r for r in _sweep() if r["scenario"] in scens], points, path,
                                 dpi=60)
    _readable(fig, path)
    assert len(fig.axes) == 3 * len(scens)
    labels = [t.get_text() for t in fig.legends[0].get_texts()]
    assert labels[:5] == ["front: reference, k alone", "front: reference, whole gain vector",
                          "front: adrc", "front: lqr", "front: this family's own gains"]
    assert labels[5:] == sorted(summary)
    for ax in fig.axes:  # one kind of label on an axis: plain numbers or powers of ten
        for axis in (ax.xaxis, ax.yaxis):
            ticks = _labels(axis)
            assert _plain_numbers(ticks) or all(t.startswith("$") for t in ticks), ticks


def test_summary_figure_widens_with_its_bars(tmp_path):
    widths = {}
    for n in (2, 12):
        path = tmp_path / f"summary_{n}.png"
        fig = plotting.summary_figure(_summary(n), SCENS, path)
        widths[n] = _readable(fig, path)[0]
        assert len(fig.axes[0].patches) == n * len(SCENS)
    assert widths[12] > widths[2]
    assert plotting.summary_figure({}, SCENS, tmp_path / "none.png") is None


def test_training_curve_ticks_have_no_offset(tmp_path):
    path = tmp_path / "training_curve.png"
    fig = plotting.training_curve_figure(np.linspace(2e5, 1.2e7, 40), np.linspace(-1800, -1100, 40),
                                         path)
    assert _is_png(path)
    ax = fig.axes[0]
    assert _overlaps(fig) == []
    labels = _labels(ax.xaxis)
    assert ax.xaxis.get_offset_text().get_text() == ""
    assert "10M" in labels and all(s == "0" or s.endswith("M") for s in labels), labels
    fig = plotting.training_curve_figure([], [], tmp_path / "empty.png")
    assert [t.get_text() for t in fig.axes[0].texts] == ["no episode finished"]
    with pytest.raises(ValueError):
        plotting.training_curve_figure([1, 2], [1], None)
