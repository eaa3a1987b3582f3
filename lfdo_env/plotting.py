"""Figures: the paper's simulation figure ("Second-order-MAS-profiles") and policy comparisons.

matplotlib is imported lazily inside each function, so ``import lfdo_env`` never needs it
(install the ``plot`` extra). networkx is not used.

Figures written to ``path`` are built as standalone :class:`matplotlib.figure.Figure`
objects on an Agg canvas: no pyplot state is touched, the global backend is left alone
and nothing leaks when many figures are saved in a loop. Without ``path`` the figure is
created through pyplot, so it shows in the current (interactive or inline) backend.
"""

from __future__ import annotations

import numpy as np

__all__ = ["plot_graph", "paper_figure", "plot_tracking_errors", "follower_colors", "FrameRenderer",
           "render_history"]

LEADER_COLOR = "black"
_DPI = 150


# -- helpers ------------------------------------------------------------------------------
def _new_figure(figsize, path, layout=None):
    if path is None:
        import matplotlib.pyplot as plt

        return plt.figure(figsize=figsize, layout=layout)
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize, layout=layout)
    FigureCanvasAgg(fig)
    return fig


def _save(fig, path, dpi=_DPI):
    if path is None:
        return
    import os

    path = os.fspath(path)
    parent = os.path.dirname(path)
    if parent:
        os.makedirs(parent, exist_ok=True)
    fig.savefig(path, dpi=dpi, bbox_inches="tight", facecolor="white")


def follower_colors(n: int) -> list:
    """One colour per follower, the same in every panel (tab10 up to 10, then viridis)."""
    import matplotlib

    if n <= 10:
        cmap = matplotlib.colormaps["tab10"]
        return [cmap(i) for i in range(n)]
    cmap = matplotlib.colormaps["viridis"]
    return [cmap(v) for v in np.linspace(0.0, 0.9, n)]


def _as_graph(graph):
    g = getattr(graph, "graph_obj", None)  # a Scenario
    if g is not None:
        return g
    if hasattr(graph, "adjacency") and hasattr(graph, "leader_links"):
        return graph
    g = getattr(graph, "graph", None)  # a Trajectory
    if g is not None and hasattr(g, "adjacency"):
        return g
    raise TypeError(f"plot_graph: expected a Graph (or a Scenario/Trajectory holding one), "
                    f"got {type(graph).__name__}")


# -- (a) the communication graph ---------------------------------------------------------
def plot_graph(ax, graph, colors=None, node_size: float | None = None, title: str | None = None):
    """Draw the leader (vertex 0) and followers 1..N of ``graph`` on ``ax``.

    Followers sit on a circle (follower 1 at the top, then clockwise); the leader sits
    outside the circle beyond the followers it talks to (at the centre when it talks to
    most of them). Follower edges are solid lines; leader edges are dashed arrows from
    the leader. Non-unit weights are written on their edges. ``graph`` may be a
    :class:`~lfdo_env.core.graph.Graph`, a Scenario or a Trajectory.
    """
    from matplotlib.patches import Circle, FancyArrowPatch

    g = _as_graph(graph)
    n = g.n
    a = np.asarray(g.adjacency)
    b = np.asarray(g.leader_links)
    colors = follower_colors(n) if colors is None else colors

    ang = np.pi / 2 - 2 * np.pi * np.arange(n) / n
    pos = np.stack([np.cos(ang), np.sin(ang)], axis=1)
    linked = np.flatnonzero(b > 0)
    mean_dir = pos[linked].mean(axis=0)
    if n == 1:
        pos = np.array([[0.0, 0.0]])
        leader = np.array([0.0, 1.2])
    elif np.linalg.norm(mean_dir) < 0.35 or len(linked) > max(2, n // 2):
        leader = np.zeros(2)
    else:
        leader = mean_dir / np.linalg.norm(mean_dir) * 1.75

    r = node_size if node_size is not None else float(np.clip(0.55 * np.sin(np.pi / max(n, 3)),
                                                              0.06, 0.17))
    fs = 11 if n <= 10 else (8 if n <= 20 else 6)

    def shrink(p, q, rp, rq):
        d = q - p
        L = np.linalg.norm(d)
        u = d / L if L > 0 else d
        return p + u * rp, q - u * rq

    unit = np.allclose(a[a > 0], 1.0) and np.allclose(b[b > 0], 1.0)
    for i, j in g.edges():
        p, q = shrink(pos[i], pos[j], r, r)
        ax.plot([p[0], q[0]], [p[1], q[1]], color="0.35", lw=1.6, zorder=1,
                solid_capstyle="round")
        if not unit:
            m = (p + q) / 2
            ax.text(m[0], m[1], f"{a[i, j]:g}", fontsize=fs - 2, ha="center", va="center",
                    bbox=dict(boxstyle="round,pad=0.1", fc="white", ec="none"), zorder=2)
    for i in linked:
        p, q = shrink(leader, pos[i], r * 1.05, r * 1.05)
        ax.add_patch(FancyArrowPatch(p, q, arrowstyle="-|>", mutation_scale=14, lw=1.6,
                                     linestyle=(0, (4, 2.5)), color=LEADER_COLOR, zorder=1,
                                     shrinkA=0, shrinkB=0))
        if not unit:
            m = (p + q) / 2
            ax.text(m[0], m[1], f"{b[i]:g}", fontsize=fs - 2, ha="center", va="center",
                    bbox=dict(boxstyle="round,pad=0.1", fc="white", ec="none"), zorder=2)

    for i in range(n):
        ax.add_patch(Circle(pos[i], r, fc=colors[i], ec="black", lw=1.2, alpha=0.9, zorder=3))
        ax.text(pos[i, 0], pos[i, 1], str(i + 1), ha="center", va="center", fontsize=fs,
                fontweight="bold", color="white", zorder=4)
    ax.add_patch(Circle(leader, r * 1.05, fc=LEADER_COLOR, ec="black", lw=1.2, zorder=3))
    ax.text(leader[0], leader[1], "0", ha="center", va="center", fontsize=fs,
            fontweight="bold", color="white", zorder=4)

    pts = np.vstack([pos, leader[None]])
    lo, hi = pts.min(axis=0) - r - 0.15, pts.max(axis=0) + r + 0.15
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])
    for s in ax.spines.values():
        s.set_visible(False)
    if title is not None:
        ax.set_title(title)
    # key: a dashed arrow means the leader sends to that follower
    from matplotlib.lines import Line2D

    ax.legend(handles=[Line2D([], [], color=LEADER_COLOR, ls=(0, (4, 2.5)), lw=1.6,
                              label="leader → follower ($b_i$)"),
                       Line2D([], [], color="0.35", lw=1.6,
                              label="follower ↔ follower ($a_{ij}$)")],
              loc="lower left", bbox_to_anchor=(1.0, 0.0), fontsize=8.5, frameon=False,
              ncol=1, handlelength=2.5)
    return ax


# -- the paper's figure -------------------------------------------------------------------
def _panel_letter(ax, letter):
    ax.set_title(f"({letter})", loc="left", fontsize=11, fontweight="bold")


def _leader(ax, t, y, label="leader"):
    ax.plot(t, y, color=LEADER_COLOR, lw=2.6, label=label, zorder=5)


def _followers(ax, t, Y, colors, ls="-", lw=1.2, alpha=1.0, zorder=3):
    for i in range(Y.shape[1]):
        ax.plot(t, Y[:, i], color=colors[i], ls=ls, lw=lw, alpha=alpha, zorder=zorder)


def _style(ax, ylabel, title, xlabel=True):
    ax.set_title(title, fontsize=10)
    ax.set_ylabel(ylabel)
    if xlabel:
        ax.set_xlabel("time $t$ (s)")
    ax.grid(True, alpha=0.3, lw=0.6)
    ax.margins(x=0)


def paper_figure(traj, path=None, axis: int = 0, dpi: int = _DPI):
    """The paper's Figure "Second-order-MAS-profiles" for a recorded Trajectory.

    Second order (8 panels): (a) communication graph; (b) positions; (c) velocities;
    (d) ``u0`` and each follower's estimate; (e) ``v0`` and the estimates; (f) ``f0`` and
    the estimates; (g) followers' estimates of their own velocities vs the true ones;
    (h) followers' disturbances and their own estimates.
    First order (6 panels): (a) graph; (b) positions; (c) ``u0`` and estimates; (d) ``f0``
    and estimates; (e) followers' disturbances and estimates; (f) adaptive gains ``d_i``.

    The leader is drawn thick black, follower ``i`` in the same colour in every panel;
    solid lines are true values, dashed lines estimates. With ``dim > 1`` only ``axis``
    is drawn (said in the title). Saves a PNG at ``dpi`` when ``path`` is given and
    returns the Figure.
    """
    from matplotlib.lines import Line2D

    d = traj.x.shape[-1]
    if not 0 <= axis < d:
        raise ValueError(f"axis: expected 0 <= axis < dim={d}, got {axis}")
    second = traj.v is not None
    n = traj.x.shape[1]
    colors = follower_colors(n)
    t = traj.t
    est = traj.estimates
    k = axis

    rows = 4 if second else 3
    fig = _new_figure((12.5, 3.05 * rows + 0.9), path)
    gs = fig.add_gridspec(rows, 2)
    axes = [fig.add_subplot(gs[r, c]) for r in range(rows) for c in range(2)]
    letters = "abcdefgh"

    plot_graph(axes[0], traj.graph, colors=colors)
    axes[0].set_title("(a) communication topology", loc="center", fontsize=11,
                      fontweight="bold")

    # estimates are dashed and drawn above the truth, so converged estimates stay
    # visible; alternate followers' dashes are offset so that coinciding estimates
    # (e.g. followers placed symmetrically on the ring) show up as alternating colours
    def dashed(i):
        return ((i % 2) * 4.0, (4.0, 4.0))

    def estimates(ax, Y):
        for i in range(Y.shape[1]):
            ax.plot(t, Y[:, i], color=colors[i], ls=dashed(i), lw=1.4, zorder=6)

    def leader_and_estimates(ax, true, estimate, sym, what):
        _leader(ax, t, true[:, k])
        estimates(ax, estimate[:, :, k])
        _style(ax, f"${sym}_0$",
               f"{what} ${sym}_0$ and followers' estimates $\\hat{{{sym}}}_{{0,i}}$")

    def own_and_estimates(ax, true, estimate, sym, what):
        _followers(ax, t, true[:, :, k], colors, lw=2.2, alpha=0.5)
        estimates(ax, estimate[:, :, k])
        _style(ax, f"${sym}_i$", f"{what} ${sym}_i$ and own estimates $\\hat{{{sym}}}_i$")

    panels = [axes[1]]
    _followers(axes[1], t, traj.x[:, :, k], colors)
    _leader(axes[1], t, traj.x0[:, k])
    _style(axes[1], "$x$", "positions $x_0$, $x_i$")
    if second:
        _followers(axes[2], t, traj.v[:, :, k], colors)
        _leader(axes[2], t, traj.v0[:, k])
        _style(axes[2], "$v$", "velocities $v_0$, $v_i$")
        leader_and_estimates(axes[3], traj.u0, est["u0"], "u", "leader's acceleration")
        leader_and_estimates(axes[4], traj.v0, est["v0"], "v", "leader's velocity")
        leader_and_estimates(axes[5], traj.f0, est["f0"], "f", "leader's disturbance")
        own_and_estimates(axes[6], traj.v, est["v"], "v", "followers' velocities")
        own_and_estimates(axes[7], traj.f_total, est["f"], "f", "followers' disturbances")
        panels = axes[1:]
    else:
        leader_and_estimates(axes[2], traj.u0, est["u0"], "u", "leader's input")
        leader_and_estimates(axes[3], traj.f0, est["f0"], "f", "leader's disturbance")
        own_and_estimates(axes[4], traj.f_total, est["f"], "f", "followers' disturbances")
        _followers(axes[5], t, est["gain"][:, :, k], colors)
        _style(axes[5], "$d_i$", "adaptive gains $d_i$")
        panels = axes[1:]
    for ax, letter in zip(panels, letters[1:], strict=False):
        _panel_letter(ax, letter)
    # x labels only on the bottom row
    for ax in axes[:-2]:
        if ax is not axes[0]:
            ax.set_xlabel("")

    # one shared legend: colours = agents, line style = true / estimate
    handles = [Line2D([], [], color=LEADER_COLOR, lw=2.6, label="leader (0)")]
    handles += [Line2D([], [], color=colors[i], lw=1.8, label=f"follower {i + 1}")
                for i in range(n)] if n <= 12 else \
        [Line2D([], [], color=colors[0], lw=1.8, label="follower 1"),
         Line2D([], [], color=colors[-1], lw=1.8, label=f"follower {n}")]
    handles += [Line2D([], [], color="0.3", lw=1.8, label="true"),
                Line2D([], [], color="0.3", lw=1.4, ls=(0, (4.0, 4.0)), label="estimate")]

    sc = traj.scenario
    name = getattr(sc, "name", "")
    title = (f"{'Second' if second else 'First'}-order MAS tracking control "
             f"(scenario '{name}', controller '{traj.controller}', N={n}"
             + (f", dim={d}: axis {k} shown" if d > 1 else "") + ")")
    fig.suptitle(title, fontsize=13, y=0.995)
    fig.tight_layout(rect=(0, 0, 1, 0.955 if second else 0.94), h_pad=1.2, w_pad=2.0)
    fig.legend(handles=handles, loc="upper center", ncol=min(len(handles), 9), fontsize=9.5,
               bbox_to_anchor=(0.5, 0.975 if second else 0.965), frameon=False,
               handlelength=2.4)
    _save(fig, path, dpi)
    return fig


# -- policy comparison --------------------------------------------------------------------
def _rms(err):
    e = np.asarray(err, float)
    if e.ndim == 1:
        return np.abs(e)
    return np.sqrt(np.mean(e.reshape(e.shape[0], -1) ** 2, axis=1))


def plot_tracking_errors(curves: dict, path=None, title: str = "RMS tracking error",
                         logy: bool = True, ax=None, dpi: int = _DPI):
    """RMS tracking error vs time for several policies on one axes.

    ``curves`` maps a label to ``(t, err)``: ``t`` (T,) and ``err`` either an already
    reduced (T,) curve or a (T, ...) tracking error (e.g. ``Trajectory.tracking_error``,
    (T, N, D)), reduced as ``sqrt(mean(err**2))`` over everything but time. ``logy``
    uses a log y-scale (zeros are floored at a tiny positive value). Draws on ``ax`` if
    given, else on a new figure; saves to ``path`` if given; returns the Figure.
    """
    if not curves:
        raise ValueError("plot_tracking_errors: no curves given")
    if ax is None:
        fig = _new_figure((8.0, 4.5), path)
        ax = fig.add_subplot(1, 1, 1)
    else:
        fig = ax.figure
    import matplotlib

    cmap = matplotlib.colormaps["tab10" if len(curves) <= 10 else "tab20"]
    styles = ["-", "--", "-.", ":"]
    for c, (label, (t, err)) in enumerate(curves.items()):
        t = np.asarray(t, float)
        y = _rms(err)
        if y.shape[0] != t.shape[0]:
            raise ValueError(f"plot_tracking_errors: curve {label!r} has {y.shape[0]} samples "
                             f"but {t.shape[0]} times")
        if logy:
            y = np.maximum(y, 1e-12)
        ax.plot(t, y, color=cmap(c % cmap.N), ls=styles[(c // 10) % len(styles)], lw=1.6,
                label=str(label))
    if logy:
        ax.set_yscale("log")
    ax.set_xlabel("time $t$ (s)")
    ax.set_ylabel(r"RMS tracking error of $x_i - x_0$")
    ax.set_title(title)
    ax.grid(True, which="major", alpha=0.35)
    if logy:
        ax.grid(True, which="minor", alpha=0.12)
    ax.margins(x=0)
    ax.legend(loc="best", fontsize=9, framealpha=0.85)
    if ax is fig.axes[0] and len(fig.axes) == 1:
        fig.tight_layout()
    _save(fig, path, dpi)
    return fig


# -- rigor: the effort/error Pareto front and rliable's figures ------------------------------
def _power(v, _pos=None) -> str:
    """A tick label as a power of ten: ``10^6``, ``2x10^6``."""
    if not np.isfinite(v) or v == 0:
        return "0" if v == 0 else ""
    e = int(np.floor(np.log10(abs(v)) + 1e-9))
    m = round(v / 10.0 ** e, 6)
    return rf"$10^{{{e}}}$" if m == 1 else rf"${m:g}\times10^{{{e}}}$"


def _plain(v, _pos=None) -> str:
    """A tick label in plain numbers: ``0.5``, ``1``, ``2``, ``20``, ``30000`` (a power of
    ten, :func:`_power`, only outside ``[1e-3, 1e5)``): never ``2.3x10^1``."""
    if not np.isfinite(v):
        return ""
    return f"{v:g}" if v == 0 or 1e-3 <= abs(v) < 1e5 else _power(v)


def _log_ticks(ax, which: str = "x") -> None:
    """Plain major ticks on a log ``which`` axis of ``ax`` (call it once its limits are
    set): the decades where they give three or more ticks in view (two where the labels
    are powers of ten), else 1-2-5 (then 1-2-3-5) in each decade, else a few evenly
    spaced values; no minor labels. The labels
    are plain numbers (``0.5``, ``1``, ``20``) unless a tick is 1e5 or more or below 1e-3:
    then all are powers of ten (``10^5``), never a mix of both on one axis."""
    from matplotlib.ticker import (
        FixedLocator,
        FuncFormatter,
        LogLocator,
        MaxNLocator,
        NullFormatter,
    )

    axis = ax.xaxis if which == "x" else ax.yaxis
    lo, hi = sorted(ax.get_xlim() if which == "x" else ax.get_ylim())
    axis.set_minor_formatter(NullFormatter())
    if not (lo > 0 and np.isfinite(hi)):
        axis.set_major_formatter(FuncFormatter(_plain))
        return

    def seen(loc):
        return [t for t in loc.tick_values(lo, hi) if lo * (1 - 1e-9) <= t <= hi * (1 + 1e-9)]

    plain = lo >= 1e-3 and hi < 1e5
    for subs in ((1.0,), (1.0, 2.0, 5.0), (1.0, 2.0, 3.0, 5.0)):
        loc = LogLocator(base=10.0, subs=subs, numticks=8)
        if len(seen(loc)) >= (3 if plain or subs != (1.0,) else 2):
            break
    else:
        even = [t for t in MaxNLocator(nbins=4).tick_values(lo, hi) if lo <= t <= hi and t > 0]
        if len(even) >= 2:
            loc = FixedLocator(even)
    axis.set_major_locator(loc)
    big = any(t >= 1e5 or t < 1e-3 for t in seen(loc))
    axis.set_major_formatter(FuncFormatter(_power if big else _plain))


def _policy_colors(n: int) -> list:
    """One colour per policy: tab10 up to 10, tab20 up to 20, then viridis."""
    import matplotlib

    if n <= 10:
        cmap = matplotlib.colormaps["tab10"]
        return [cmap(i) for i in range(n)]
    if n <= 20:  # the dark ten first, then the light ones: neighbours differ in hue
        cmap = matplotlib.colormaps["tab20"]
        return [cmap((2 * i) % 20 + (2 * i) // 20) for i in range(n)]
    cmap = matplotlib.colormaps["viridis"]
    return [cmap(v) for v in np.linspace(0.0, 0.95, n)]


def _label_width(labels, fontsize: float = 9.0) -> float:
    """Rough width in inches of the longest of ``labels`` at ``fontsize`` points."""
    return 0.58 * fontsize / 72.0 * max((len(str(s)) for s in labels), default=0)


def _figure_legend(fig, handles, labels, where: str = "right", fontsize: float = 9.0):
    """One legend for the whole figure, outside every panel (constrained layout makes the
    room): ``right`` in as many columns as keep it no taller than the figure, ``below``
    in a row of up to four."""
    if where == "below":
        return fig.legend(handles, labels, loc="outside lower center", fontsize=fontsize,
                          ncols=min(len(labels), 4), frameon=False)
    rows = max(1, int((fig.get_figheight() - 0.3) / (2.0 * fontsize / 72.0)))
    return fig.legend(handles, labels, loc="outside right upper", fontsize=fontsize,
                      ncols=max(1, -(-len(labels) // rows)), frameon=False)


def _legend_width(labels, fontsize: float, height: float) -> float:
    """The width in inches a right-hand :func:`_figure_legend` of ``labels`` takes."""
    rows = max(1, int((height - 0.3) / (2.0 * fontsize / 72.0)))
    ncols = max(1, -(-len(labels) // rows))
    return ncols * (_label_width(labels, fontsize) + 0.55) + 0.1


def pareto_figure(sweep: list, points: dict, path=None, dpi: int = _DPI):
    """The classical fronts, RMS error against total effort, tracking effort and peak
    ``|u|`` (three panels), one row of panels per scenario; every other policy a point
    with its 95% interval.

    ``sweep``: rows of ``pareto.csv`` (``scenario, front, policy, rms_error, effort,
    tracking_effort, peak_u, peak_u_transient``, ...): each front (``k-sweep``: the
    paper's controller with k alone swept; ``reference``: the same over its whole gain
    vector, one point per budget; ``adrc``, ``lqr``; ``family``: that scenario's own
    gains; any other front of the rows, e.g. a new classical design, in a style of its own) as
    markers with the line of its non-dominated points; rows whose episodes
    diverged are left off and counted in the title. The peak panel uses the transient
    peak (first 10% of the horizon) where the points have it, else the overall peak.
    ``points``: ``{scenario: {policy: {"rms_error": m, "effort": m, ...}}}`` with each
    ``m`` a summary metric (``iqm``, ``ci_low``, ``ci_high``). One legend for the figure,
    right of the panels. Returns the Figure.
    """
    scens = list(dict.fromkeys(r["scenario"] for r in sweep))
    if not scens:
        raise ValueError("pareto_figure: empty sweep")
    # every front of the rows is drawn (a new classical design's too: it takes the next
    # spare style); the first ones keep the colours the shipped figures have
    fronts = list(dict.fromkeys(r.get("front", "k-sweep") for r in sweep))
    known = {"k-sweep": ("0.3", "."), "reference": ("tab:red", "s"),
             "adrc": ("tab:green", "^"), "lqr": ("tab:purple", "v"),
             "family": ("tab:brown", "D")}
    spare = iter([("tab:olive", "P"), ("tab:cyan", "X"), ("tab:pink", "*"), ("tab:gray", "h")]
                 * (1 + len(fronts) // 4))
    order = list(known)
    fronts.sort(key=lambda f: order.index(f) if f in order else len(order))
    styles = {f: known[f] if f in known else next(spare) for f in fronts}
    pols = sorted({p for s in scens for p in points.get(s, {})})
    colors = _policy_colors(len(pols))
    markers = "osD^v<>PX*"
    names = {"k-sweep": "front: reference, k alone",
             "reference": "front: reference, whole gain vector",
             "family": "front: this family's own gains"}
    legend_labels = [names.get(f, f"front: {f}") for f in fronts] + pols
    height = 3.4 * len(scens) + 0.4
    fig = _new_figure((14.0 + _legend_width(legend_labels, 9.0, height), height), path,
                      layout="constrained")
    labels = {"effort": r"total effort $\mathrm{mean}_i \int |u_i|^2 dt$",
              "tracking_effort": r"tracking effort $\mathrm{mean}_i \int "
                                 r"|g_i u_i+f_i-u_0-f_0|^2 dt$",
              "peak_u_transient": r"peak $|u_i|$, first 10% of the horizon",
              "peak_u": r"peak $|u_i|$"}
    short = {"effort": "effort", "tracking_effort": "tracking effort",
             "peak_u_transient": "transient peak input", "peak_u": "peak input"}
    legend = {}
    for i, s in enumerate(scens):
        everything = [r for r in sweep if r["scenario"] == s]
        rows = [r for r in everything if not int(r.get("diverged", 0) or 0)]
        gone = len(everything) - len(rows)
        note = f"; {gone} diverged" if gone else ""
        peak = "peak_u_transient" if any("peak_u_transient" in m for m in
                                         points.get(s, {}).values()) or not points.get(s) \
            else "peak_u"
        for j, xkey in enumerate(("effort", "tracking_effort", peak)):
            ax = fig.add_subplot(len(scens), 3, 3 * i + j + 1)
            for front in fronts:
                mine = [r for r in rows if r.get("front", "k-sweep") == front
                        and r.get(xkey) not in (None, "")]
                if not mine:
                    continue
                col, mk = styles[front]
                xy = sorted((float(r[xkey]), float(r["rms_error"])) for r in mine)
                ax.plot([p[0] for p in xy], [p[1] for p in xy], mk, color=col, ms=4,
                        alpha=0.8, ls="none")
                env, best = [], np.inf  # the non-dominated points, left to right
                for x, y in xy:
                    if y < best:
                        env.append((x, y))
                        best = y
                name = names.get(front, f"front: {front}")
                h, = ax.plot([p[0] for p in env], [p[1] for p in env], "-", color=col,
                             lw=1.3, marker=mk, ms=4, markevery=[0])
                legend.setdefault(name, h)
            for c, p in enumerate(pols):
                m = points.get(s, {}).get(p)
                if not m or "rms_error" not in m or xkey not in m:
                    continue
                my, mx = m["rms_error"], m[xkey]
                h = ax.errorbar([mx["iqm"]], [my["iqm"]],
                                xerr=[[mx["iqm"] - mx["ci_low"]], [mx["ci_high"] - mx["iqm"]]],
                                yerr=[[my["iqm"] - my["ci_low"]], [my["ci_high"] - my["iqm"]]],
                                fmt=markers[c % len(markers)], color=colors[c], ms=5,
                                capsize=2)
                legend.setdefault(p, h)
            ax.set_xscale("log")
            ax.set_yscale("log")
            ax.set_xlabel(labels[xkey], fontsize=9)
            ax.set_ylabel("RMS tracking error", fontsize=9)
            ax.set_title(f"{s}: {short[xkey]}{note}", fontsize=10)
            ax.tick_params(labelsize=8.5)
            ax.grid(True, which="both", alpha=0.25)
            _log_ticks(ax, "x")
            _log_ticks(ax, "y")
    keep = [k for k in legend_labels if k in legend]
    _figure_legend(fig, [legend[k] for k in keep], keep, "right", 9.0)
    fig.suptitle("RMS tracking error against effort: the classical fronts and every policy "
                 "(IQM with its 95% interval)", fontsize=12)
    _save(fig, path, dpi)
    return fig


_METRIC_NAMES = {"rms_error": "RMS tracking error"}


def interval_figure(summary: dict, scenarios: list, path=None, metric: str = "rms_error",
                    dpi: int = _DPI):
    """rliable's interval-estimate plot, drawn here: the IQM of ``metric`` per policy
    (rows) and scenario (panels, three to a row) with its 95% bootstrap interval, from
    ``summary.json``'s cells (``iqm``, ``ci_low``, ``ci_high``).

    The IQM is a dot in every cell, the interval a bar around it: a cell of one score
    (a deterministic controller's single ``paper`` episode) has a zero-width interval and
    shows the dot alone; a policy that did not run a scenario says so. A panel is on a
    log axis (plain tick labels) when its values are positive and span more than 3x. The
    figure is 0.28 in per policy row tall (at least 2.6 in per panel row). Returns the
    Figure."""
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    pols = [p for p in summary if any(metric in summary[p].get(s, {}) for s in scenarios)]
    scens = [s for s in scenarios if any(metric in summary[p].get(s, {}) for p in pols)]
    if not pols or not scens:
        raise ValueError("interval_figure: nothing to plot")
    ncols = min(len(scens), 3)
    nrows = -(-len(scens) // ncols)
    panel_h = max(2.6, 0.28 * len(pols) + 1.0)
    fig = _new_figure((_label_width(pols, 9.0) + 0.5 + 3.3 * ncols, panel_h * nrows + 0.9),
                      path, layout="constrained")
    axes = fig.subplots(nrows, ncols, squeeze=False, sharey=True)
    colors = _policy_colors(len(pols))
    what = _METRIC_NAMES.get(metric, metric.replace("_", " "))
    for k, s in enumerate(scens):
        ax = axes[k // ncols][k % ncols]
        vals = []
        for i, p in enumerate(pols):
            c = summary[p].get(s, {}).get(metric)
            if not c or not np.isfinite(c.get("iqm", np.nan)):
                ax.annotate("not run", (0.02, i), xycoords=("axes fraction", "data"),
                            va="center", fontsize=8, color="0.45")
                continue
            lo, hi = c.get("ci_low", c["iqm"]), c.get("ci_high", c["iqm"])
            if np.isfinite(lo) and np.isfinite(hi) and hi > lo:
                ax.barh(i, hi - lo, left=lo, height=0.6, color=colors[i], alpha=0.75,
                        ec=colors[i], lw=0.8)
                vals += [lo, hi]
            ax.plot([c["iqm"]], [i], "o", ms=5.5, mfc=colors[i], mec="black", mew=0.8,
                    zorder=3)
            vals.append(c["iqm"])
        vals = np.array(vals, float)
        if vals.size and np.all(vals > 0) and vals.max() > 3.0 * vals.min():
            ax.set_xscale("log")
            pad = (vals.max() / vals.min()) ** 0.06
            ax.set_xlim(vals.min() / pad, vals.max() * pad)
            _log_ticks(ax, "x")
        ax.set_title(s, fontsize=11)
        ax.set_xlabel(f"{what} (IQM)", fontsize=9)
        ax.tick_params(axis="x", labelsize=8.5)
        ax.tick_params(axis="y", labelsize=9, length=0)
        ax.grid(True, axis="x", which="major", alpha=0.3)
        for side in ("top", "right", "left"):
            ax.spines[side].set_visible(False)
    for k in range(len(scens), nrows * ncols):
        fig.delaxes(axes[k // ncols][k % ncols])
    axes[0][0].set_yticks(range(len(pols)), pols)
    axes[0][0].set_ylim(len(pols) - 0.5, -0.5)  # the first policy on top
    handles = [Line2D([], [], ls="none", marker="o", ms=5.5, mfc="0.6", mec="black", mew=0.8),
               Patch(color="0.6", alpha=0.75)]
    _figure_legend(fig, handles, ["IQM", "95% bootstrap interval (none for a single score)"],
                   "below", 9.0)
    fig.suptitle(f"{what}: IQM per policy and scenario, with its 95% interval", fontsize=12)
    _save(fig, path, dpi)
    return fig


def profile_bands(scores: dict, taus, reps: int = 500, seed: int = 0) -> tuple:
    """rliable's performance profiles of ``scores`` (policy -> ``(runs, tasks)``) at
    ``taus`` with their 95% bands: ``(profiles, cis)``, ``cis[p]`` = ``(lower, upper)``.

    The bootstrap draws the tasks (episodes) as well as the runs (``task_bootstrap``):
    over runs alone a deterministic controller (one run) has a band of zero width. Seeded
    (``seed``; numpy's global stream, which rliable 1.2 draws from, is put back), so a
    figure is the same on every run."""
    import warnings

    from rliable import library as rly

    saved = np.random.get_state()
    np.random.seed(seed)
    try:
        with warnings.catch_warnings():  # arch's notice that random_state is deprecated
            warnings.simplefilter("ignore", FutureWarning)
            prof, cis = rly.create_performance_profile(scores, np.asarray(taus, float),
                                                       reps=reps, task_bootstrap=True)
    finally:
        np.random.set_state(saved)
    return prof, cis


def performance_profile_figure(scores: dict, path=None, dpi: int = _DPI,
                               xlabel: str = r"RMS error of reference / policy's ($\tau$)",
                               reps: int = 500):
    """rliable's performance profile: for each policy, the fraction of (run, episode)
    scores above tau, with its 95% band (:func:`profile_bands`: a ``fill_between`` per
    policy) on a log tau axis with plain ticks, dotted at tau = 1 (as good as the
    reference); ``scores`` maps a policy to a matrix (runs x tasks) of higher-is-better
    scores. The legend sits right of the axes. Returns the Figure."""
    if not scores:
        raise ValueError("performance_profile_figure: no scores")
    finite = np.concatenate([np.asarray(v, float).ravel() for v in scores.values()])
    finite = finite[np.isfinite(finite) & (finite > 0)]
    if not finite.size:
        raise ValueError("performance_profile_figure: no positive finite score")
    lo, hi = max(float(finite.min()), 1e-3), float(finite.max())
    if hi <= lo:
        lo, hi = lo / 2.0, hi * 2.0
    taus = np.geomspace(lo * 0.9, hi * 1.1, 80)
    prof, cis = profile_bands(scores, taus, reps=reps)
    names = list(prof)
    height = max(4.5, 0.22 * (len(names) + 1) + 1.0)  # room for the legend's rows
    fig = _new_figure((6.5 + _legend_width(names + ["tau = 1"], 9.0, height), height), path,
                      layout="constrained")
    ax = fig.add_subplot(1, 1, 1)
    colors = _policy_colors(len(names))
    styles = ["-", "--", "-.", ":"]
    handles = []
    for c, p in enumerate(names):
        low, up = cis[p]
        ax.fill_between(taus, low, up, color=colors[c], alpha=0.18, lw=0)
        h, = ax.plot(taus, prof[p], color=colors[c], ls=styles[(c // 10) % len(styles)],
                     lw=1.8)
        handles.append(h)
    handles.append(ax.axvline(1.0, color="0.35", ls=":", lw=1.2))
    ax.set_xscale("log")
    ax.set_xlim(taus[0], taus[-1])
    ax.set_ylim(-0.02, 1.02)
    _log_ticks(ax, "x")
    ax.set_xlabel(xlabel, fontsize=10)
    ax.set_ylabel(r"fraction of episodes with score > $\tau$", fontsize=10)
    ax.tick_params(labelsize=9)
    ax.grid(True, which="major", alpha=0.3)
    ax.set_title("performance profile over the families' episodes (95% CI bands)",
                 fontsize=11)
    _figure_legend(fig, handles, names + [r"$\tau$ = 1: the reference's error"], "right",
                   9.0)
    _save(fig, path, dpi)
    return fig


def summary_figure(summary: dict, scenarios: list, path=None, metric: str = "rms_error",
                   dpi: int = 120):
    """``summary.png``: the mean of ``metric`` (log axis) with its standard deviation per
    scenario (groups) and policy (bars), from ``summary.json``'s cells; the figure widens
    with the bars, its legend sits right of the axes. ``None`` when there is nothing to
    draw, else the Figure."""
    pols = list(summary)
    cols = [s for s in scenarios if any(s in summary[p] for p in pols)]
    if not pols or not cols:
        return None
    group = max(1.3, 0.16 * len(pols))
    height = max(4.2, 0.2 * len(pols) + 1.0)
    fig = _new_figure((1.4 + group * len(cols) + _legend_width(pols, 9.0, height), height),
                      path, layout="constrained")
    ax = fig.add_subplot()
    width = 0.8 / len(pols)
    colors = _policy_colors(len(pols))
    handles = []
    for k, p in enumerate(pols):
        cells = [summary[p].get(c, {}).get(metric, {}) for c in cols]
        means = [c.get("mean", np.nan) for c in cells]
        stds = [c.get("std", 0.0) for c in cells]
        handles.append(ax.bar(np.arange(len(cols)) + (k - (len(pols) - 1) / 2) * width, means,
                              width, yerr=stds, color=colors[k], capsize=2,
                              error_kw={"lw": 0.8}))
    ax.set_xticks(np.arange(len(cols)), cols)
    ax.set_yscale("log")
    _log_ticks(ax, "y")
    what = _METRIC_NAMES.get(metric, metric.replace("_", " "))
    ax.set_ylabel(f"{what} (mean ± std)", fontsize=10)
    ax.tick_params(labelsize=9)
    ax.grid(axis="y", alpha=0.3)
    _figure_legend(fig, handles, pols, "right", 9.0)
    _save(fig, path, dpi)
    return fig


def _steps_label(v, _pos=None) -> str:
    """``0``, ``500k``, ``2M``, ``1.5M``: step counts without an offset."""
    a = abs(v)
    if a >= 1e6:
        return f"{v / 1e6:g}M"
    if a >= 1e3:
        return f"{v / 1e3:g}k"
    return f"{v:g}"


def training_curve_figure(steps, returns, path=None, dpi: int = 120):
    """lfdo-train's ``training_curve.png``: the mean episode return per follower against
    follower-steps (ticks as ``2M``, no ``1e7`` offset); an empty curve says that no
    episode finished. Returns the Figure."""
    from matplotlib.ticker import FuncFormatter

    steps, returns = np.asarray(steps, float).ravel(), np.asarray(returns, float).ravel()
    if steps.shape != returns.shape:
        raise ValueError(f"training_curve_figure: {steps.size} steps but {returns.size} "
                         "returns")
    fig = _new_figure((6.0, 3.5), path, layout="constrained")
    ax = fig.add_subplot()
    if steps.size:
        ax.plot(steps, returns, ".-", ms=3)
    else:
        ax.text(0.5, 0.5, "no episode finished", transform=ax.transAxes, ha="center",
                va="center", fontsize=11, color="0.4")
    ax.xaxis.set_major_formatter(FuncFormatter(_steps_label))
    ax.set_xlabel("follower-steps")
    ax.set_ylabel("mean episode return per follower")
    ax.set_title("training curve")
    ax.grid(alpha=0.3)
    _save(fig, path, dpi)
    return fig


# -- frames for rgb_array rendering (NumPy raster, no matplotlib figure) ---------------------
# tab10, the colours matplotlib's "C0".."C9" name (follower i gets C{i % 10}, as in draw())
_TAB10 = np.array([[31, 119, 180], [255, 127, 14], [44, 160, 44], [214, 39, 40],
                   [148, 103, 189], [140, 86, 75], [227, 119, 194], [127, 127, 127],
                   [188, 189, 34], [23, 190, 207]], dtype=np.float32)
_BLACK = np.zeros(3, np.float32)
_GREY = np.full(3, 153.0, np.float32)  # matplotlib's "0.6"
_MAX_SAMPLES = 4096  # per segment: a segment never has more pixels than this canvas' perimeter


def _stencil(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pixel offsets (dy, dx) of a centred boolean mask."""
    dy, dx = np.nonzero(mask)
    return dy - mask.shape[0] // 2, dx - mask.shape[1] // 2


def _disc(radius: float) -> tuple[np.ndarray, np.ndarray]:
    r = int(np.ceil(radius))
    yy, xx = np.mgrid[-r:r + 1, -r:r + 1]
    return _stencil(yy * yy + xx * xx <= radius * radius + 0.5)


def _star(outer: float, inner: float) -> tuple[np.ndarray, np.ndarray]:
    """A five-pointed star (point up), as matplotlib's ``marker="*"``."""
    ang = np.pi / 2 + np.arange(10) * np.pi / 5
    rad = np.where(np.arange(10) % 2 == 0, outer, inner)
    px, py = rad * np.cos(ang), -rad * np.sin(ang)  # image rows grow downwards
    r = int(np.ceil(outer))
    yy, xx = np.mgrid[-r:r + 1, -r:r + 1].astype(float)
    inside = np.zeros(yy.shape, bool)
    for k in range(10):  # even-odd ray casting over the polygon's 10 edges
        x1, y1, x2, y2 = px[k], py[k], px[k - 1], py[k - 1]
        cross = (y1 > yy) != (y2 > yy)
        xint = x1 + (yy - y1) * (x2 - x1) / np.where(y2 == y1, 1.0, y2 - y1)
        inside ^= cross & (xx < xint)
    return _stencil(inside)


class FrameRenderer:
    """The picture of an episode so far, drawn with NumPy into a preallocated raster.

    The same drawing as :func:`lfdo_env.envs.parallel.draw`'s figure: dim 1, positions
    against time (leader black, 2 px; follower ``i`` in colour ``C{i % 10}``); dim >= 2, the
    plane of the first two axes with trails (alpha 0.5), graph edges (grey) and leader links
    (dashed black) at the current positions, followers as dots and the leader as a star, on
    equal axes that fit everything drawn. Axis labels and the title (scenario and time) are
    set in matplotlib's DejaVu Sans when matplotlib is installed (glyphs cached), and left
    out without it; there are no ticks. ``frame`` returns a fresh ``(height, width, 3)``
    uint8 array (the raster itself is reused).
    """

    def __init__(self, width: int = 480, height: int = 320):
        self.W, self.H = int(width), int(height)
        # the plot area: matplotlib's default subplot margins (left .125, right .9,
        # bottom .11, top .88)
        self.left, self.right = int(0.125 * self.W), int(0.9 * self.W)
        self.top, self.bottom = int(0.12 * self.H), int(0.89 * self.H)
        self.img = np.empty((self.H, self.W, 3), np.uint8)
        self._dot = _disc(3.0)
        self._star = _star(7.0, 2.9)
        self._font = None  # False: matplotlib missing
        self._text = {}
        self._backgrounds = {}

    # -- text ---------------------------------------------------------------------------
    def _bitmap(self, s: str) -> np.ndarray | None:
        """Grey-level coverage (0..1) of ``s`` in DejaVu Sans 9 pt at 80 dpi, or None."""
        if s in self._text:
            return self._text[s]
        if self._font is None:
            try:
                from matplotlib import font_manager, ft2font

                self._font = ft2font.FT2Font(font_manager.findfont("DejaVu Sans"))
            except Exception:  # noqa: BLE001  (no matplotlib, or no font: no text)
                self._font = False
        bm = None
        if self._font:
            f = self._font
            f.set_size(9, 80)
            f.set_text(s, 0.0)
            f.draw_glyphs_to_bitmap()
            a = np.asarray(f.get_image(), dtype=np.float32) / 255.0
            rows, cols = np.nonzero(a > 0)
            bm = a[:rows.max() + 1, :cols.max() + 1] if rows.size else None
        if len(self._text) > 256:  # titles carry the time: keep the cache small
            self._text.clear()
        self._text[s] = bm
        return bm

    def _put_text(self, img, s: str, cx: int, cy: int, rotate: bool = False) -> None:
        bm = self._bitmap(s)
        if bm is None:
            return
        if rotate:
            bm = np.rot90(bm)
        h, w = bm.shape
        y0, x0 = max(cy - h // 2, 0), max(cx - w // 2, 0)
        h, w = min(h, self.H - y0), min(w, self.W - x0)
        region = img[y0:y0 + h, x0:x0 + w].astype(np.float32)
        region *= 1.0 - bm[:h, :w, None]
        img[y0:y0 + h, x0:x0 + w] = region.astype(np.uint8)

    def _background(self, xlabel: str, ylabel: str) -> np.ndarray:
        """White canvas, the plot area's frame and the axis labels (cached)."""
        key = (xlabel, ylabel)
        bg = self._backgrounds.get(key)
        if bg is None:
            bg = np.full((self.H, self.W, 3), 255, np.uint8)
            L, R, T, B = self.left, self.right, self.top, self.bottom
            bg[T, L:R + 1] = bg[B, L:R + 1] = 0
            bg[T:B + 1, L] = bg[T:B + 1, R] = 0
            self._put_text(bg, xlabel, (L + R) // 2, B + 16)
            self._put_text(bg, ylabel, L - 16, (T + B) // 2, rotate=True)
            self._backgrounds[key] = bg
        return bg

    # -- painting -----------------------------------------------------------------------
    def _inside(self, xi, yi):
        return (xi > self.left) & (xi < self.right) & (yi > self.top) & (yi < self.bottom)

    def _paint(self, xi, yi, color, alpha: float) -> None:
        keep = self._inside(xi, yi)
        xi, yi = xi[keep], yi[keep]
        if color.ndim == 2:
            color = color[keep]
        img = self.img
        if alpha >= 1.0:
            img[yi, xi] = color
        else:
            old = img[yi, xi].astype(np.float32)
            img[yi, xi] = (old + alpha * (color - old)).astype(np.uint8)

    def _lines(self, p, q, color, alpha: float = 1.0, dash: int = 0, width: int = 1) -> None:
        """Segments ``p[s] -> q[s]`` (pixel coordinates, (S, 2)); ``color`` (3,) or (S, 3);
        ``dash`` > 0 draws ``dash`` pixels on, ``dash`` off."""
        if len(p) == 0:
            return
        d = q - p
        n = np.minimum(np.ceil(np.abs(d).max(axis=1)).astype(np.int64) + 1, _MAX_SAMPLES)
        seg = np.repeat(np.arange(len(p)), n)
        k = np.arange(int(n.sum())) - np.repeat(np.cumsum(n) - n, n)
        frac = k / np.maximum(n - 1, 1)[seg]
        xs = np.rint(p[seg, 0] + d[seg, 0] * frac).astype(np.int64)
        ys = np.rint(p[seg, 1] + d[seg, 1] * frac).astype(np.int64)
        col = color[seg] if color.ndim == 2 else color
        if dash:
            on = (k // dash) % 2 == 0
            xs, ys = xs[on], ys[on]
            col = col[on] if col.ndim == 2 else col
        for w in range(width):
            self._paint(xs, ys + w, col, alpha)

    def _marks(self, pts, color, stencil) -> None:
        dy, dx = stencil
        xs = (np.rint(pts[:, 0])[:, None].astype(np.int64) + dx).ravel()
        ys = (np.rint(pts[:, 1])[:, None].astype(np.int64) + dy).ravel()
        col = np.repeat(color, len(dx), axis=0) if color.ndim == 2 else color
        self._paint(xs, ys, col, 1.0)

    def _transform(self, xs, ys, equal: bool):
        """Data -> pixel maps fitting every finite point of ``xs``, ``ys`` (5 % margins)."""
        ok = np.isfinite(xs) & np.isfinite(ys)
        if not ok.any():
            lo = np.zeros(2)
            hi = np.ones(2)
        else:
            lo = np.array([xs[ok].min(), ys[ok].min()])
            hi = np.array([xs[ok].max(), ys[ok].max()])
        span = np.maximum(hi - lo, 1e-9)
        lo, span = lo - 0.05 * span, 1.1 * span
        pw, ph = self.right - self.left - 2, self.bottom - self.top - 2
        sx, sy = pw / span[0], ph / span[1]
        if equal:
            sx = sy = min(sx, sy)
        cx, cy = lo + span / 2
        mx, my = (self.left + self.right) / 2, (self.top + self.bottom) / 2

        def to_px(x, y):
            px = np.clip(mx + (x - cx) * sx, -1e6, 1e6)
            py = np.clip(my - (y - cy) * sy, -1e6, 1e6)
            return np.nan_to_num(np.stack([px, py], axis=-1), nan=-1e6)

        return to_px

    # -- the frame ----------------------------------------------------------------------
    def frame(self, t, x0, x, edges=(), links=(), title: str = "") -> np.ndarray:
        """The picture of ``t`` (T,), leader ``x0`` (T, dim) and followers ``x``
        (T, N, dim); ``edges`` follower pairs and ``links`` followers the leader reaches
        (drawn dim >= 2). Returns a new (H, W, 3) uint8 array."""
        t = np.asarray(t, float)
        x0 = np.asarray(x0, float)
        x = np.asarray(x, float)
        n, dim = x.shape[1], x.shape[2]
        colors = _TAB10[np.arange(n) % 10]
        if dim == 1:
            np.copyto(self.img, self._background("t (s)", "position"))
            tt = np.repeat(t[:, None], n + 1, axis=1)
            ys = np.concatenate([x0[:, :1], x[:, :, 0]], axis=1)
            to_px = self._transform(tt.ravel(), ys.ravel(), equal=False)
            pts = to_px(tt, ys)  # (T, 1 + N, 2)
            if len(t) > 1:
                for i in range(n):
                    self._lines(pts[:-1, 1 + i], pts[1:, 1 + i], colors[i])
                self._lines(pts[:-1, 0], pts[1:, 0], _BLACK, width=2)
            else:
                self._marks(pts[0, 1:], colors, self._dot)
                self._marks(pts[0, :1], _BLACK, self._dot)
        else:
            np.copyto(self.img, self._background("x[0]", "x[1]"))
            allx = np.concatenate([x0[:, None, :2], x[:, :, :2]], axis=1)
            to_px = self._transform(allx[..., 0].ravel(), allx[..., 1].ravel(), equal=True)
            pts = to_px(allx[..., 0], allx[..., 1])  # (T, 1 + N, 2)
            cur, cur0 = pts[-1, 1:], pts[-1, 0]
            if len(t) > 1:
                tp, tq = pts[:-1, 1:].reshape(-1, 2), pts[1:, 1:].reshape(-1, 2)
                self._lines(tp, tq, np.tile(colors, (len(t) - 1, 1)), alpha=0.5)
                self._lines(pts[:-1, 0], pts[1:, 0], _BLACK, alpha=0.5)
            e = np.asarray(list(edges), dtype=np.int64).reshape(-1, 2)
            self._lines(cur[e[:, 0]], cur[e[:, 1]], _GREY)
            li = np.asarray(list(links), dtype=np.int64)
            self._lines(cur[li], np.repeat(cur0[None], len(li), axis=0), _BLACK, dash=4)
            self._marks(cur, colors, self._dot)
            self._marks(cur0[None], _BLACK, self._star)
        if title:
            self._put_text(self.img, title, (self.left + self.right) // 2, self.top - 12)
        return self.img.copy()


def render_history(history, scenario, dim: int, renderer: FrameRenderer | None = None):
    """The rgb_array frame of an episode ``history`` of ``(t, x0, x)`` snapshots (as the
    envs record them) for ``scenario`` (its graph's edges and leader links are drawn)."""
    r = renderer if renderer is not None else FrameRenderer()
    t = np.array([h[0] for h in history])
    x0 = np.array([h[1] for h in history])
    x = np.array([h[2] for h in history])
    return render_arrays(t, x0, x, scenario, r)


def render_arrays(t, x0, x, scenario, renderer: FrameRenderer):
    """:func:`render_history` from stacked arrays ``t`` (T,), ``x0`` (T, dim), ``x``
    (T, N, dim)."""
    edges, links = (), ()
    if x.shape[-1] >= 2:
        g = scenario.graph_obj
        edges = g.edges()
        links = np.flatnonzero(g.leader_links > 0)
    title = f"{scenario.name}  t = {t[-1]:.2f} s"
    return renderer.frame(t, x0, x, edges, links, title)
