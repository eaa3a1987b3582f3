"""The paper's tracking-error bounds, from a scenario's rate bounds.

- :func:`first_order_bound`: Theorem ``ui-analysis-first``, (e_limit) (and (e_boundedness)
  with ``transient=True``).
- :func:`second_order_bounds`: Theorem ``ui-analysis-second``, ``(delta, epsilon)`` from
  (e-boundedness-second-order) and (e-limit-second-order), through the Lyapunov equations
  ``P_k Q_k + Q_k^T P_k = -I`` of ``Q1``, ``Q2``, ``Q3`` in its proof.

Norms stack all followers and all axes (with dim > 1 every matrix becomes ``Q (x) I_dim``,
which leaves the eigenvalues, hence the bounds, unchanged). Rate bounds (Assumptions 1-2):
``q0 = ||f0' 1_N|| = sqrt(N) sup ||f0'||`` and ``q1 = sup ||[f_1' ... f_N']||``, bounded
by ``sqrt(sum_i (sup ||f_i'||)^2)``.
"""

from __future__ import annotations

import numpy as np

from ..errors import ConfigError
from .scenario import Scenario, get_scenario
from .system import instantiate


def _finite_rate(name: str, sig, dim: int) -> float:
    r = sig.rate_bound(dim)
    if r is None or not np.isfinite(r):
        raise ConfigError(f"{name}: has no finite rate bound ({sig!r}); the paper's bounds "
                          "need Assumptions 1-2 (bounded rates of change)")
    return float(r)


def rate_bounds(scenario: Scenario | str) -> dict:
    """``{"w": sup|u0'|, "q0": ..., "q1": ...}`` of Assumptions 1-2."""
    sc = get_scenario(scenario)
    d, n = sc.dim, sc.n
    w = _finite_rate("leader_input", sc.leader_input, d)
    q0 = np.sqrt(n) * _finite_rate("leader_disturbance", sc.leader_disturbance, d)
    q1 = float(np.sqrt(sum(_finite_rate(f"follower_disturbances[{i}]", f, d) ** 2
                           for i, f in enumerate(sc.follower_disturbances))))
    return {"w": w, "q0": float(q0), "q1": q1}


def _initial_errors(sc: Scenario) -> dict:
    """Estimation and tracking errors at t = 0 (every estimate starts at zero)."""
    inst = instantiate(sc, np.random.default_rng(0))
    u0, f0 = (s(np.zeros(1), sc.dim)[0] for s in inst.signals[:2])
    f = np.stack([s(np.zeros(1), sc.dim)[0] for s in inst.signals[2:]])
    ones = np.ones((sc.n, 1))
    return {"e_x": inst.x_init[1:] - inst.x_init[0], "e_v": inst.v_init[1:] - inst.v_init[0],
            "e_u": -u0 * ones, "e_0f": -f0 * ones, "e_f": -f, "v": inst.v_init[1:],
            "v0": inst.v_init[0] * ones}


def first_order_bound(scenario: Scenario | str = "paper-first-order", transient: bool = False) -> float:
    """Theorem 1: ``lim ||e|| <= (q0 / lambda + q1 / l) / (k lambda)``, lambda = lambda_min(H).

    With ``transient=True``, the bound (e_boundedness) valid for all t > 0 instead:
    ``||e(0)|| + (||e_0f(0)|| + ||e_u(0)|| + ||e_f(0)|| + q0/lambda + q1/l) / (k lambda)``.
    """
    sc = get_scenario(scenario)
    lam = sc.graph_obj.lambda_min
    r = rate_bounds(sc)
    steady = r["q0"] / lam + r["q1"] / sc.l
    if not transient:
        return float(steady / (sc.k * lam))
    e0 = _initial_errors(sc)
    nrm = np.linalg.norm
    return float(nrm(e0["e_x"]) + (nrm(e0["e_0f"]) + nrm(e0["e_u"]) + nrm(e0["e_f"]) + steady)
                 / (sc.k * lam))


def lyapunov(q: np.ndarray) -> np.ndarray:
    """P with ``P Q + Q^T P = -I`` (Q Hurwitz), by the Kronecker-product linear system."""
    m = q.shape[0]
    eye = np.eye(m)
    lhs = np.kron(eye, q.T) + np.kron(q.T, eye)
    p = np.linalg.solve(lhs, -eye.reshape(-1)).reshape(m, m)
    return (p + p.T) / 2


def q_matrices(scenario: Scenario | str = "paper") -> tuple:
    """``(Q1, Q2, Q3)`` of the proof of Theorem 2 (each 2N x 2N)."""
    sc = get_scenario(scenario)
    h = sc.graph_obj.h_matrix
    n = sc.n
    i, z = np.eye(n), np.zeros((n, n))
    q1 = np.block([[-h, i], [-h, z]])
    q2 = np.block([[-sc.l * i, i], [-sc.l * i, z]])
    q3 = np.block([[z, i], [-sc.k * h, -i]])
    return q1, q2, q3


def second_order_bounds(scenario: Scenario | str = "paper") -> tuple[float, float]:
    """Theorem 2: ``(delta, epsilon)`` with ``||e(t)|| <= delta`` and ``lim ||e|| <= epsilon``.

    ``e`` stacks position and velocity tracking errors of all followers, so both bound
    every follower's ``||[x_i - x_0; v_i - v_0]||``.
    """
    sc = get_scenario(scenario)
    if sc.order != 2:
        raise ConfigError("scenario: second_order_bounds needs order=2")
    r = rate_bounds(sc)
    ps = [lyapunov(q) for q in q_matrices(sc)]
    lo = [np.linalg.eigvalsh(p)[0] for p in ps]
    hi = [np.linalg.eigvalsh(p)[-1] for p in ps]  # = ||P|| (symmetric PD)
    gain = [hi[k] * hi[k] / lo[k] for k in range(3)]  # lambda_max(P) ||P|| / lambda_min(P)
    cond = [np.sqrt(hi[k] / lo[k]) for k in range(3)]
    s2 = np.sqrt(2.0)
    epsilon = gain[2] * (2 * s2 * gain[1] * r["q1"] + 2 * s2 * gain[0] * r["q0"])
    e0 = _initial_errors(sc)
    nrm = np.linalg.norm
    e_norm = nrm(np.concatenate([e0["e_x"].ravel(), e0["e_v"].ravel()]))
    evf = nrm(np.concatenate([-e0["v"].ravel(), e0["e_f"].ravel()]))
    e0vf = nrm(np.concatenate([-e0["v0"].ravel(), e0["e_0f"].ravel()]))
    eu = nrm(e0["e_u"])
    delta = cond[2] * e_norm + gain[2] * (
        2 * cond[1] * evf + 2 * s2 * gain[1] * r["q1"] + 2 * cond[0] * e0vf
        + 2 * gain[0] * np.sqrt(2 * (eu ** 2 + r["q0"] ** 2)) + s2 * eu)
    return float(delta), float(epsilon)
