"""The paper's tracking-error bounds, from a scenario's rate bounds.

- :func:`first_order_bound`: Theorem ``ui-analysis-first``, (e_limit) (and (e_boundedness)
  with ``transient=True``).
- :func:`second_order_bounds`: Theorem ``ui-analysis-second``, ``(delta, epsilon)`` from
  (e-boundedness-second-order) and (e-limit-second-order), through the Lyapunov equations
  ``P_k Q_k + Q_k^T P_k = -I`` of ``Q1``, ``Q2``, ``Q3`` in its proof.
- :func:`u0_error_bound`: a proven ``sup ||e_u||`` (the proofs assume ``||e_u(0)||``).

Where the printed constants do not follow from the proofs, the functions return the
corrected ones and take ``printed=True`` for the formulas as printed; the transient bounds
take ``seed=`` so that they use the initial errors of ``simulate(..., seed=seed)``. Both
are explained in docs/paper-notes.md.

Norms stack all followers and all axes (with dim > 1 every matrix becomes ``Q (x) I_dim``,
which leaves the eigenvalues, hence the bounds, unchanged). Rate bounds (Assumptions 1-2):
``q0 = ||f0' 1_N|| = sqrt(N) sup ||f0'||`` and ``q1 = sup ||[f_1' ... f_N']||``, bounded
by ``sqrt(sum_i (sup ||f_i'||)^2)``.

Every function that takes a scenario refuses (a ConfigError naming the field and the
assumption) the scenarios the paper's theorems do not cover: ``directed=True`` (the proofs
need a symmetric positive definite ``H``), ``switching`` (a fixed graph), and the axes
``delay > 0``, ``packet_loss > 0``, ``noise_std != 0`` (instant, lossless, exact
communication and measurement) and ``input_gain != 1`` (the input enters with gain 1),
and the gain vector beyond the printed one (``kv``, ``f0_rate``, ``f_rate`` other than
1), see :func:`check_assumptions`; the bound functions take ``controller=`` and refuse
any controller but the paper's ``"reference"`` (``observer-pd`` and the classical designs
on it are outside the theorems).
"""

from __future__ import annotations

import numpy as np

from .axes import AXES
from .errors import ConfigError
from .scenario import Scenario, get_scenario
from .system import instantiate

# (field, is the assumption violated?, the paper's assumption): the graph's, then every
# robustness axis that breaks one (lfdo_env.core.axes.AXES)
_ASSUMPTIONS = (
    ("directed", lambda sc: bool(sc.directed), "an undirected graph: the proofs use a "
     "symmetric, positive definite H = L + B and its lambda_min(H)"),
    ("switching", lambda sc: sc.switching is not None, "a fixed graph: the Lyapunov functions "
     "are built on one H"),
) + tuple((ax.field, lambda sc, ax=ax: ax.on(sc.axis_value(ax.field)), ax.assumption)
          for ax in AXES if ax.assumption is not None)
_GAIN_ASSUMPTIONS = (
    # the gain vector beyond k, l, tau: the theorems are proven for the printed law and
    # observers, whose error matrices (Q1, Q2, Q3) and coupling constants have these at 1
    ("kv", lambda sc: sc.kv != 1.0, "the velocity-error gain 1 of (controller-second): "
     "Q3 of Theorem 2's proof and its coupling constants are built on it"),
    ("f0_rate", lambda sc: sc.f0_rate != 1.0, "the printed f0 observer (rate 1): the error "
     "dynamics of Theorem 1's proof and Q1 of Theorem 2's"),
    ("f_rate", lambda sc: sc.f_rate != 1.0, "the printed f_i observer (rate 1): Q2 of "
     "Theorem 2's proof"),
)
CONTROLLER = "reference"
"""The controller the theorems are about: the paper's (controller-first /
controller-second). Any other (``observer-pd``, the classical designs ``adrc``, ``lqr``
that run it, the ablations, consensus) is refused where a function takes ``controller``."""


def check_assumptions(scenario: Scenario | str, what: str = "the paper's bounds",
                      controller: str = CONTROLLER, gains: bool = True) -> Scenario:
    """The scenario if the paper's theorems cover it, else a ConfigError naming the field
    whose value breaks an assumption (``controller``: the controller run on it, refused
    unless it is the paper's ``"reference"``; ``gains=False``: leave out the gain vector,
    for the results that do not depend on the controller: the rate bounds and Lemma
    u0-analysis, whose observer is the same under every gain)."""
    if controller != CONTROLLER:
        raise ConfigError(f"controller: {controller!r} is not the paper's controller (the "
                          f"theorems are proven for {CONTROLLER!r}: (controller-first), "
                          f"(controller-second) with the printed observers); {what} do not "
                          "apply to it")
    sc = get_scenario(scenario)
    for name, violated, assumption in _ASSUMPTIONS + (_GAIN_ASSUMPTIONS if gains else ()):
        if violated(sc):
            shown = "set" if name == "switching" else repr(getattr(sc, name))
            raise ConfigError(f"{name}: {shown} is outside the paper's assumptions ({assumption}); "
                              f"{what} do not apply to this scenario")
    return sc


def _finite_rate(name: str, sig, dim: int) -> float:
    r = sig.rate_bound(dim)
    if r is None or not np.isfinite(r):
        raise ConfigError(f"{name}: has no finite rate bound ({sig!r}); the paper's bounds "
                          "need Assumptions 1-2 (bounded rates of change)")
    return float(r)


def rate_bounds(scenario: Scenario | str) -> dict:
    """``{"w": sup|u0'|, "q0": ..., "q1": ...}`` of Assumptions 1-2."""
    sc = check_assumptions(scenario, "Assumptions 1-2's rate bounds", gains=False)
    d, n = sc.dim, sc.n
    w = _finite_rate("leader_input", sc.leader_input, d)
    q0 = np.sqrt(n) * _finite_rate("leader_disturbance", sc.leader_disturbance, d)
    q1 = float(np.sqrt(sum(_finite_rate(f"follower_disturbances[{i}]", f, d) ** 2
                           for i, f in enumerate(sc.follower_disturbances))))
    return {"w": w, "q0": float(q0), "q1": q1}


def _initial_errors(sc: Scenario, seed: int = 0) -> dict:
    """Estimation and tracking errors at t = 0 (every estimate starts at zero), for the
    random parts drawn as ``simulate(sc, seed=seed)`` draws them."""
    inst = instantiate(sc, np.random.default_rng(seed))
    u0, f0 = (s(np.zeros(1), sc.dim)[0] for s in inst.signals[:2])
    f = np.stack([s(np.zeros(1), sc.dim)[0] for s in inst.signals[2:]])
    ones = np.ones((sc.n, 1))
    return {"e_x": inst.x_init[1:] - inst.x_init[0], "e_v": inst.v_init[1:] - inst.v_init[0],
            "e_u": -u0 * ones, "e_0f": -f0 * ones, "e_f": -f, "v": inst.v_init[1:],
            "v0": inst.v_init[0] * ones}


def u0_error_bound(scenario: Scenario | str = "paper", seed: int = 0) -> float:
    """A proven bound on ``sup_t ||e_u(t)||`` from the proof of Lemma ``u0-analysis``.

    ``V_1 = e_u^T H e_u / 2 + sum_i (d_i - beta)^2 / (2 tau_i)`` is nonincreasing for
    ``beta = w`` (per axis; summed over axes), so with ``d_i(0) = 0``::

        ||e_u(t)||^2 <= (e_u(0)^T H e_u(0) + dim w^2 sum_i 1 / tau_i) / lambda_min(H).

    The proofs of both theorems use ``||e_u(t)|| <= ||e_u(0)||`` instead, which the lemma
    does not show (see docs/paper-notes.md).
    """
    sc = check_assumptions(scenario, "Lemma u0-analysis's bound", gains=False)
    h = sc.graph_obj.h_matrix
    eu = _initial_errors(sc, seed)["e_u"]
    w = rate_bounds(sc)["w"]
    v1 = float(np.sum(eu * (h @ eu))) + sc.dim * w * w * float(np.sum(1.0 / sc.tau_vec))
    return float(np.sqrt(v1 / sc.graph_obj.lambda_min))


def _eu_sup(sc: Scenario, seed: int, printed: bool) -> float:
    if printed:
        return float(np.linalg.norm(_initial_errors(sc, seed)["e_u"]))
    return u0_error_bound(sc, seed)


def first_order_bound(scenario: Scenario | str = "paper-first-order", transient: bool = False,
                      seed: int = 0, printed: bool = False,
                      controller: str = CONTROLLER) -> float:
    """Theorem 1: ``lim ||e|| <= (q0 / lambda + q1 / l) / (k lambda)``, lambda = lambda_min(H).

    With ``transient=True``, the bound (e_boundedness) valid for all t > 0 instead:
    ``||e(0)|| + (||e_0f(0)|| + sup ||e_u|| + ||e_f(0)|| + q0/lambda + q1/l) / (k lambda)``,
    with the initial errors of ``simulate(scenario, seed=seed)`` (they differ between seeds
    only where the scenario has random parts; pass the seed you simulate with). ``sup ||e_u||``
    is :func:`u0_error_bound` (proven); ``printed=True`` uses ``||e_u(0)||`` as the paper
    does. The limit bound does not depend on either.
    """
    sc = check_assumptions(scenario, "Theorem 1's bounds", controller)
    lam = sc.graph_obj.lambda_min
    r = rate_bounds(sc)
    steady = r["q0"] / lam + r["q1"] / sc.l
    if not transient:
        return float(steady / (sc.k * lam))
    e0 = _initial_errors(sc, seed)
    nrm = np.linalg.norm
    return float(nrm(e0["e_x"]) + (nrm(e0["e_0f"]) + _eu_sup(sc, seed, printed) + nrm(e0["e_f"])
                                   + steady) / (sc.k * lam))


def lyapunov(q: np.ndarray) -> np.ndarray:
    """P with ``P Q + Q^T P = -I`` (Q Hurwitz), by the Bartels-Stewart method (scipy).

    ``solve_continuous_lyapunov(A, C)`` solves ``A X + X A^T = C``; with ``A = Q^T`` and
    ``C = -I`` that is our equation. O(m^3) for m x m (the Kronecker form was O(m^6)).
    """
    from scipy.linalg import solve_continuous_lyapunov  # here: keeps `import lfdo_env` light

    q = np.asarray(q, float)
    p = solve_continuous_lyapunov(q.T, -np.eye(q.shape[0]))
    return (p + p.T) / 2


def q_matrices(scenario: Scenario | str = "paper", controller: str = CONTROLLER) -> tuple:
    """``(Q1, Q2, Q3)`` of the proof of Theorem 2 (each 2N x 2N)."""
    sc = check_assumptions(scenario, "Theorem 2's matrices", controller)
    h = sc.graph_obj.h_matrix
    n = sc.n
    i, z = np.eye(n), np.zeros((n, n))
    q1 = np.block([[-h, i], [-h, z]])
    q2 = np.block([[-sc.l * i, i], [-sc.l * i, z]])
    q3 = np.block([[z, i], [-sc.k * h, -i]])
    return q1, q2, q3


def second_order_bounds(scenario: Scenario | str = "paper", seed: int = 0,
                        printed: bool = False,
                        controller: str = CONTROLLER) -> tuple[float, float]:
    """Theorem 2: ``(delta, epsilon)`` with ``||e(t)|| <= delta`` and ``lim ||e|| <= epsilon``.

    ``e`` stacks position and velocity tracking errors of all followers, so both bound
    every follower's ``||[x_i - x_0; v_i - v_0]||``. Initial errors are those of
    ``simulate(scenario, seed=seed)``.

    Each Lyapunov stage ``V = e^T P e / 2``, ``V' <= -||e||^2 / 2 + ||e|| ||P|| L`` gives
    ``lim ||e|| <= s g L`` and ``||e(t)|| <= sqrt(lambda_max / lambda_min) ||e(0)|| + s g sup L``
    with ``g = lambda_max(P) ||P|| / lambda_min(P)``. The proof's own inequalities give
    ``s = 2``; the printed (e-boundedness-second-order), (e-limit-second-order) have
    ``s = sqrt(2)``, because the step back from ``sqrt(V)`` to ``||e|| <= sqrt(2 V /
    lambda_min)`` is dropped. By default we return the corrected bounds (``s = 2`` at each
    of the three stages, so ``epsilon`` is twice the printed value) with the proven
    :func:`u0_error_bound` for ``sup ||e_u||``; ``printed=True`` returns the formulas as
    printed (``s = sqrt(2)``, ``sup ||e_u|| = ||e_u(0)||``). See docs/paper-notes.md.
    """
    sc = check_assumptions(scenario, "Theorem 2's bounds", controller)
    if sc.order != 2:
        raise ConfigError("scenario: second_order_bounds needs order=2")
    r = rate_bounds(sc)
    ps = [lyapunov(q) for q in q_matrices(sc)]
    eig = [np.linalg.eigvalsh(p) for p in ps]
    lo = [e[0] for e in eig]
    hi = [e[-1] for e in eig]  # = ||P|| (symmetric PD)
    s = np.sqrt(2.0) if printed else 2.0
    gain = [s * hi[k] * hi[k] / lo[k] for k in range(3)]  # s lambda_max(P) ||P|| / lambda_min(P)
    cond = [np.sqrt(hi[k] / lo[k]) for k in range(3)]
    s2 = np.sqrt(2.0)
    e0 = _initial_errors(sc, seed)
    nrm = np.linalg.norm
    e_norm = nrm(np.concatenate([e0["e_x"].ravel(), e0["e_v"].ravel()]))
    evf = nrm(np.concatenate([-e0["v"].ravel(), e0["e_f"].ravel()]))  # hat v(0) = 0
    e0vf = nrm(np.concatenate([-e0["v0"].ravel(), e0["e_0f"].ravel()]))
    eu = _eu_sup(sc, seed, printed)
    # Part a) ||l_1|| <= sqrt(||e_u||^2 + q0^2); Part b) ||l_2|| <= q1;
    # Part c) ||l_3|| <= sqrt(2) ||e_vf|| + sqrt(2) ||e_0vf|| + ||e_u||.
    sup_0vf = cond[0] * e0vf + gain[0] * np.sqrt(eu ** 2 + r["q0"] ** 2)
    sup_vf = cond[1] * evf + gain[1] * r["q1"]
    delta = cond[2] * e_norm + gain[2] * (s2 * sup_vf + s2 * sup_0vf + eu)
    epsilon = gain[2] * (s2 * gain[1] * r["q1"] + s2 * gain[0] * r["q0"])
    return float(delta), float(epsilon)
