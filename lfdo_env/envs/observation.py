"""The followers' observations: layout, names and the compiled per-follower kernel.

Observation of follower i (every block has D entries unless noted; ``obs_scale`` multiplies
every block except the last two scalars). Only quantities follower i may know under the
paper's communication model (own rows, neighbours' relative positions and shared
estimates, the leader's position and input when ``b_i > 0``):

====  =========================================================  ==========================
 #    entry                                                      notes
====  =========================================================  ==========================
 0    ``x_i``                                                    own position
 1    ``sum_j a_ij (x_i - x_j)``                                 neighbours' rel. positions
 2    ``b_i (x_i - x_0)``                                        0 unless linked
 3    ``1[b_i > 0] x_0``                                         leader position, masked
 4    ``1[b_i > 0] u_0``                                         leader input, masked
 5    ``sum_j a_ij (hat u0_i - hat u0_j)``                       shared u0 estimates
 6    ``sum_j a_ij (hat f0_i - hat f0_j)``                       shared f0 estimates
 7    ``sum_j a_ij (hat v0_i - hat v0_j)``                       second order only
 .    ``u_ref_i``                                                the paper's input,
                                                                 (controller-first/-second)
 .    ``hat u0_i``, ``hat f0_i``, ``hat f_i``, ``d_i``           own estimates / gain
 .    ``hat v0_i``, ``hat v_i``                                  second order only
 .    ``1[b_i > 0]``                                             scalar, unscaled
 .    ``t / duration``                                           scalar, unscaled
====  =========================================================  ==========================

Robustness axes (docs/model.md): with measurement noise, entries 0-4 are what follower i
measures, the very samples its controller and observers use over the coming step (the
kernel's ``Batch.nz`` of the current ``step_idx``): ``x_i + n``, ``sum_j a_ij (x_i - x_j +
n_ij)``, ``b_i (x_i - x_0 + n_i0)``, ``x_0 + n_0``, ``u_0 + n_u``. With delayed or lossy
communication, entries 5-7 use the neighbours' estimates as received (``Batch.rx``).

With ``obs_integral=True`` (observation layout ``lfdo-obs/2``) D entries follow the two
scalars: the leaky integral of follower i's *measured local tracking error* ``xi_i = sum_j
a_ij (x_i - x_j) + b_i (x_i - x_0)`` (entries 1 + 2, as measured, noise included; times
``obs_scale``), ``z_i' = xi_i - z_i / INTEGRAL_TAU``, zero at the start of an episode, held
exactly over each step (``z <- e^{-dt/tau} z + (1 - e^{-dt/tau}) tau xi``). A memoryless
policy cannot remove a steady offset from the current error alone (in steady state the
error is small and the base undoes a constant correction); its integral grows with the
offset, as an integral controller's state does. Every quantity in it is local.

With ``obs_specs=True`` five scalars follow (:data:`SPEC_NAMES`): the scenario's noise
standard deviations (position, relative positions, leader input; times ``obs_scale``),
its delay in seconds and its packet-loss probability, known to a follower from its
datasheets, not measured.

``obs_dim = 12 D + 2`` (first order) or ``15 D + 2`` (second order), plus D with
``obs_integral`` and 5 with ``obs_specs``. The true ``f_i``, ``f_0``, ``v_0``, the
velocities ``v_i`` (unmeasured in the paper) and non-neighbours never enter. ``u_ref_i``
itself depends only on local quantities (see :mod:`lfdo_env.core.rhs`).
"""

from __future__ import annotations

import numpy as np

from ..core import axes as _axes
from ..core import layout as lo
from ..core._jit import jit
from ..errors import ConfigError

SPEC_NAMES = _axes.SPEC_NAMES
"""The ``obs_specs`` entries (from the axes table, :data:`lfdo_env.core.axes.SPECS`): what
a follower's datasheets state about its sensors and its links (the three noise standard
deviations, times ``obs_scale``; the delay in seconds; the loss probability). The input
gain is not among them: it is the unknown."""
SPEC_CFG = tuple(lo.AXIS_CFG[sp.slot] for sp in _axes.SPECS)
"""The config entries behind :data:`SPEC_NAMES`, in order."""


def spec_multipliers(obs_scale: float, dt: float) -> np.ndarray:
    """What each spec entry's config slot is multiplied by in the observation (its unit)."""
    unit = {"scale": obs_scale, "dt": dt, "1": 1.0}
    return np.array([unit[sp.unit] for sp in _axes.SPECS])


EST_ROWS_1 = (lo.OUT_UREF, lo.OUT_U0, lo.OUT_F0, lo.OUT_F, lo.OUT_GAIN)
"""Output rows that follow the relative blocks in a first-order observation."""
EST_ROWS_2 = EST_ROWS_1 + (lo.OUT_V0, lo.OUT_V)
"""The same in second order."""


OBS_LAYOUT_VERSION = 2
"""Version of the observation layout. Bump it (and add its spec list to
:data:`LAYOUT_SPECS`) whenever the entries change, e.g. when an axis adds a datasheet
entry: a policy records the layout it was trained on and refuses any other. Version 2
adds the ``obs_integral`` block; a layout without it is still version 1 (the same entries),
so that every model trained on version 1 keeps running."""
LAYOUT_SPECS = {1: ("noise_std_position", "noise_std_relative", "noise_std_leader_input",
                    "delay_s", "packet_loss")}
LAYOUT_SPECS[2] = LAYOUT_SPECS[1]
"""The ``obs_specs`` entries of each layout version (frozen: a model trained on version 1
keeps reading these five, whatever the axes table holds today)."""
INTEGRAL_TAU = 5.0
"""Time constant (s) of the leaky error integral of ``obs_integral`` (module docstring):
it forgets the initial transient within a few tens of seconds and holds a steady offset
as ``INTEGRAL_TAU`` times the offset."""


def obs_layout(order: int, dim: int, obs_specs: bool = False, version: int | None = None,
               obs_integral: bool = False) -> str:
    """The name of an observation layout, e.g. ``"lfdo-obs/1 order=2 dim=1 specs=none"``,
    ``"... specs=noise_std_position,...,packet_loss"`` or, with the error integral, ``"lfdo-obs/2
    order=2 dim=1 integral=5s specs=none"``: what a run's config records and what a policy
    compares with its env's. ``version`` None: 2 with ``obs_integral``, else 1."""
    if version is None:
        version = 2 if obs_integral else 1
    if version not in LAYOUT_SPECS:
        raise ConfigError(f"obs_layout: unknown layout version {version!r}; this lfdo_env "
                          f"knows {sorted(LAYOUT_SPECS)}")
    if obs_integral and version < 2:
        raise ConfigError(f"obs_layout: layout version {version} has no error integral "
                          "(obs_integral needs version 2)")
    specs = ",".join(LAYOUT_SPECS[version]) if obs_specs else "none"
    integral = f" integral={INTEGRAL_TAU:g}s" if obs_integral else ""
    return f"lfdo-obs/{version} order={int(order)} dim={int(dim)}{integral} specs={specs}"


def obs_dim(order: int, dim: int, obs_specs: bool = False, obs_integral: bool = False) -> int:
    """Length of one follower's observation."""
    return ((12 if order == 1 else 15) * dim + 2 + (dim if obs_integral else 0)
            + (len(SPEC_NAMES) if obs_specs else 0))


OBS_ENTRIES = (
    ("x", 0, True, "own position x_i"),
    ("rel_nbr_x", 0, True, "sum_j a_ij (x_i - x_j): the neighbours' relative positions"),
    ("rel_leader_x", 0, True, "b_i (x_i - x_0): 0 unless linked to the leader"),
    ("leader_x0", 0, True, "1[b_i > 0] x_0: the leader's position, 0 unless linked"),
    ("leader_u0", 0, True, "1[b_i > 0] u_0: the leader's input, 0 unless linked"),
    ("rel_nbr_u0hat", 0, True, "sum_j a_ij (hat u0_i - hat u0_j): shared u0 estimates"),
    ("rel_nbr_f0hat", 0, True, "sum_j a_ij (hat f0_i - hat f0_j): shared f0 estimates"),
    ("rel_nbr_v0hat", 2, True, "sum_j a_ij (hat v0_i - hat v0_j): shared v0 estimates"),
    ("u_ref", 0, True, "u_ref_i: the base controller's input now"),
    ("u0hat", 0, True, "hat u0_i: own estimate of the leader's input"),
    ("f0hat", 0, True, "hat f0_i: own estimate of the leader's disturbance"),
    ("fhat", 0, True, "hat f_i: own estimate of its own disturbance"),
    ("gain", 0, True, "d_i: own adaptive observer gain"),
    ("v0hat", 2, True, "hat v0_i: own estimate of the leader's velocity"),
    ("vhat", 2, True, "hat v_i: own velocity estimate"),
    ("leader_linked", 0, False, "1[b_i > 0]: 1 if linked to the leader (one scalar)"),
    ("time_fraction", 0, False, "t / duration (one scalar)"),
    ("err_integral", 0, True, "obs_integral=True: leaky integral of the measured local "
                              "tracking error (layout lfdo-obs/2)"),
)
"""The observation's entries, in order (module docstring): ``(name, order, scaled,
meaning)``; ``order`` 2 where the entry exists in second order only (0: both orders);
``scaled`` where ``obs_scale`` multiplies it. Every entry but the two scalars has ``dim``
components (``x[0]``, ``x[1]``, ... when ``dim > 1``); ``err_integral`` only with
``obs_integral``; the :data:`SPEC_NAMES` scalars follow with ``obs_specs``.
:func:`obs_names` reads it; the env card (docs/env-card.md) renders it."""
SCALARS = ("leader_linked", "time_fraction")
"""The entries of one component whatever ``dim``."""


def obs_names(order: int, dim: int, obs_specs: bool = False,
              obs_integral: bool = False) -> list[str]:
    """Names of the observation entries, in order (the envs' ``obs_names``): an
    :data:`OBS_ENTRIES` name per component, ``name[a]`` for axis ``a`` when ``dim > 1``."""
    names = []
    for name, only, _, _ in OBS_ENTRIES:
        if (only and only != order) or (name == "err_integral" and not obs_integral):
            continue
        if name in SCALARS or dim == 1:
            names.append(name)
        else:
            names += [f"{name}[{a}]" for a in range(dim)]
    return names + (list(SPEC_NAMES) if obs_specs else [])


def state_names(order: int, n: int, dim: int) -> list[str]:
    """Names of the global state's entries, in order (``env.state()``,
    :meth:`~lfdo_env.envs.features.Features.state`): the leader's ``x0`` (and ``v0``), the
    followers' ``x_1`` ... ``x_N`` (and ``v_1`` ...), the true signals ``u0``, ``f0``, ``f_1``
    ..., every follower's estimates ``u0hat_1`` ..., ``f0hat_1`` ..., ``fhat_1`` ...,
    ``gain_1`` ... (and ``v0hat_1`` ..., ``vhat_1`` ...), then ``time_fraction``; an axis
    suffix ``[a]`` on each when ``dim > 1``."""
    def axes(name):
        return [name] if dim == 1 else [f"{name}[{a}]" for a in range(dim)]

    def each(name):
        return [x for i in range(n) for x in axes(f"{name}_{i + 1}")]

    second = order == 2
    names = axes("x0") + (axes("v0") if second else []) + each("x") + (each("v") if second
                                                                        else [])
    names += axes("u0") + axes("f0") + each("f")
    for est in ("u0hat", "f0hat", "fhat", "gain") + (("v0hat", "vhat") if second else ()):
        names += each(est)
    return names + ["time_fraction"]


def make_follower_obs(axes: bool):
    """:func:`follower_obs` for the paper's system (``axes=False``) or with the axes."""

    @jit(inline="always")
    def follower_obs(y, out, u0, i, ev, ctx, row):
        """Follower i's observation into ``row`` (its obs_dim entries but the specs), for
        one environment: ``y`` its packed state, ``out`` its outputs, ``u0`` its true
        signal channels, ``ev`` its :class:`~lfdo_env.core.layout.Env`, ``ctx = (scale,
        tf, g_u, g_f0, g_v0)``: obs_scale, time fraction and the use flags of the shared
        estimates (0 for the consensus controller, which has none). Reads only what
        follower i may know (module docstring)."""
        scale, tf, g_u, g_f0, g_v0 = ctx
        D, order = ev.dim, ev.order
        ox = 2 * D
        n_rows = 5 if order == 1 else 7
        o_rows = (4 + (3 if order == 1 else 4)) * D
        bi = ev.b[i]
        link = 1.0 if bi > 0.0 else 0.0
        for a in range(D):
            p = i * D + a
            xi = y[ox + p]
            x0 = y[a]
            relx = 0.0
            relu = 0.0
            relf = 0.0
            relv = 0.0
            for q in range(ev.nbr_idx.shape[1]):
                w = ev.nbr_w[i, q]
                if w == 0.0:
                    break
                j = ev.nbr_idx[i, q]
                relx += w * (xi - y[ox + j * D + a])
                if axes and ev.comm:  # the estimates as received (held, delayed, lost)
                    relu += w * (out[lo.OUT_U0, i, a] - g_u * ev.rx[i, q, 0, a])
                    relf += w * (out[lo.OUT_F0, i, a] - g_f0 * ev.rx[i, q, 1, a])
                    relv += w * (out[lo.OUT_V0, i, a] - g_v0 * ev.rx[i, q, 2, a])
                else:
                    relu += w * (out[lo.OUT_U0, i, a] - out[lo.OUT_U0, j, a])
                    relf += w * (out[lo.OUT_F0, i, a] - out[lo.OUT_F0, j, a])
                    relv += w * (out[lo.OUT_V0, i, a] - out[lo.OUT_V0, j, a])
            if axes and ev.noisy:  # what follower i measures (comm.fill_noise), as its controller
                nz = ev.nz
                row[a] = scale * (xi + nz[i, lo.NZ_X, a])
                row[D + a] = scale * (relx + nz[i, lo.NZ_RELN, a])
                row[2 * D + a] = scale * bi * (xi - x0 + nz[i, lo.NZ_REL0, a])
                row[3 * D + a] = scale * link * (x0 + nz[i, lo.NZ_X0, a])
                row[4 * D + a] = scale * link * (u0[a] + nz[i, lo.NZ_U0, a])
            else:
                row[a] = scale * xi
                row[D + a] = scale * relx
                row[2 * D + a] = scale * bi * (xi - x0)
                row[3 * D + a] = scale * link * x0
                row[4 * D + a] = scale * link * u0[a]
            row[5 * D + a] = scale * relu
            row[6 * D + a] = scale * relf
            if order == 2:
                row[7 * D + a] = scale * relv
            row[o_rows + a] = scale * out[lo.OUT_UREF, i, a]
            row[o_rows + D + a] = scale * out[lo.OUT_U0, i, a]
            row[o_rows + 2 * D + a] = scale * out[lo.OUT_F0, i, a]
            row[o_rows + 3 * D + a] = scale * out[lo.OUT_F, i, a]
            row[o_rows + 4 * D + a] = scale * out[lo.OUT_GAIN, i, a]
            if n_rows == 7:
                row[o_rows + 5 * D + a] = scale * out[lo.OUT_V0, i, a]
                row[o_rows + 6 * D + a] = scale * out[lo.OUT_V, i, a]
        row[o_rows + n_rows * D] = link
        row[o_rows + n_rows * D + 1] = tf

    return follower_obs


# Variants as module globals (see lfdo_env.core.integrators: never closure cells).
follower_obs_paper = make_follower_obs(False)
follower_obs_axes = make_follower_obs(True)
