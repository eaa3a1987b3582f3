"""Communication graphs: followers' weighted undirected adjacency ``A`` plus leader links ``b``.

The paper's notation (section "Preliminaries"): ``L`` is the followers' Laplacian,
``B = diag(b_1, ..., b_N)`` the leader adjacency, and ``H = L + B`` must be positive
definite, which holds iff the leader (vertex 0) is globally reachable (Lemma
``H-notation``). Every follower is indexed from 0 here (follower ``i`` of the paper is
row ``i - 1``).
"""

from __future__ import annotations

import numbers
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from ..errors import ConfigError, GraphError, check_array, check_int

PRESETS = ("paper", "line", "ring", "star", "complete", "random")
MAX_FOLLOWERS = 10_000
"""Most followers a graph may have (more is a GraphError naming ``n_followers``)."""


@dataclass(frozen=True, eq=False)
class Graph:
    """A validated leader-follower communication graph.

    Attributes
    ----------
    adjacency : ndarray (N, N)
        Symmetric, non-negative follower weights ``a_ij`` with zero diagonal.
    leader_links : ndarray (N,)
        Leader weights ``b_i`` (``> 0`` iff follower ``i`` hears the leader).
    name : str
        Preset name or ``"custom"``.
    """

    adjacency: np.ndarray
    leader_links: np.ndarray
    name: str = "custom"
    _eig: np.ndarray = field(init=False, repr=False)

    def __post_init__(self):
        a = check_array("graph", self.adjacency, (None, None))
        if a.shape[0] != a.shape[1]:
            raise GraphError(f"graph: adjacency must be square, found shape {a.shape}")
        n = a.shape[0]
        if n < 1:
            raise GraphError("graph: need at least one follower")
        if np.any(a < 0):
            raise GraphError("graph: adjacency weights must be non-negative")
        if np.any(np.diag(a) != 0):
            raise GraphError("graph: adjacency must have a zero diagonal (no self-loops)")
        if not np.allclose(a, a.T, rtol=0, atol=1e-12):
            raise GraphError("graph: adjacency must be symmetric (the follower graph is undirected)")
        b = check_array("leader_links", self.leader_links, (n,), nonneg=True)
        if not isinstance(self.name, str):
            raise GraphError(f"graph: the graph's name must be a string, got {self.name!r}")
        if not np.any(b > 0):
            raise GraphError("leader_links: at least one follower must be linked to the leader")
        with np.errstate(over="ignore", invalid="ignore"):  # overflow is refused just below
            a = (a + a.T) / 2
            h = np.diag(a.sum(axis=1)) - a + np.diag(b)
        if not np.all(np.isfinite(h)):
            raise GraphError("graph: the weights are too large (H = L + B overflows float64)")
        # Reachability is structural (a graph search), not numerical: with extreme but
        # valid weights (a leader link of 1e10) the smallest eigenvalue of H is lost in
        # the round-off of the largest. The eigenvalues are kept for reporting.
        unreached = sorted(set(range(n)) - _reachable(a, b))
        if unreached:
            raise GraphError(
                "graph: the leader is not globally reachable (H = L + B is not positive "
                f"definite); followers {[i + 1 for i in unreached]} (1-based) have no path "
                "to a leader-linked follower"
            )
        eig = np.linalg.eigvalsh(h)
        a.setflags(write=False)
        b = b.copy()
        b.setflags(write=False)
        object.__setattr__(self, "adjacency", a)
        object.__setattr__(self, "leader_links", b)
        object.__setattr__(self, "_eig", eig)

    @property
    def n(self) -> int:
        """Number of followers N."""
        return self.adjacency.shape[0]

    @cached_property
    def laplacian(self) -> np.ndarray:
        """``L`` (N, N): ``l_ii = sum_j a_ij``, ``l_ij = -a_ij``."""
        return np.diag(self.adjacency.sum(axis=1)) - self.adjacency

    @cached_property
    def leader_matrix(self) -> np.ndarray:
        """``B = diag(b)`` (N, N)."""
        return np.diag(self.leader_links)

    @cached_property
    def h_matrix(self) -> np.ndarray:
        """``H = L + B`` (N, N), positive definite."""
        return self.laplacian + self.leader_matrix

    @property
    def lambda_min(self) -> float:
        """Smallest eigenvalue of ``H`` (``underline{lambda}(H)`` in the paper)."""
        return float(self._eig[0])

    @property
    def eigenvalues(self) -> np.ndarray:
        return self._eig.copy()

    @cached_property
    def neighbors(self) -> tuple:
        """``neighbors[i]``: indices j with ``a_ij > 0`` (0-based)."""
        return tuple(np.flatnonzero(row > 0) for row in self.adjacency)

    @cached_property
    def padded_neighbors(self) -> tuple[np.ndarray, np.ndarray]:
        """``(idx (N, K), weight (N, K))``, K = max degree (>= 1), weight 0 pads the end."""
        k = max(1, max(len(nb) for nb in self.neighbors))
        idx = np.zeros((self.n, k), dtype=np.int64)
        w = np.zeros((self.n, k))
        for i, nb in enumerate(self.neighbors):
            idx[i, : len(nb)] = nb
            w[i, : len(nb)] = self.adjacency[i, nb]
        return idx, w

    def edges(self) -> list[tuple[int, int]]:
        """Undirected follower edges ``(i, j)`` with ``i < j`` (0-based)."""
        i, j = np.nonzero(np.triu(self.adjacency))
        return list(zip(i.tolist(), j.tolist()))

    def __repr__(self) -> str:
        return (f"Graph(name={self.name!r}, n={self.n}, edges={len(self.edges())}, "
                f"leader_links={self.leader_links.tolist()}, lambda_min={self.lambda_min:.4g})")


def _reachable(a: np.ndarray, b: np.ndarray) -> set:
    seen = set(np.flatnonzero(b > 0).tolist())
    frontier = list(seen)
    while frontier:
        i = frontier.pop()
        for j in np.flatnonzero(a[i] > 0).tolist():
            if j not in seen:
                seen.add(j)
                frontier.append(j)
    return seen


def _ring(n: int) -> np.ndarray:
    a = np.zeros((n, n))
    if n == 2:
        a[0, 1] = a[1, 0] = 1.0
    elif n > 2:
        for i in range(n):
            a[i, (i + 1) % n] = a[(i + 1) % n, i] = 1.0
    return a


def preset_adjacency(name: str, n: int, rng: np.random.Generator | None = None,
                     edge_prob: float = 0.3) -> np.ndarray:
    """Unit-weight adjacency of a preset graph with ``n`` followers."""
    if name in ("paper", "ring"):
        return _ring(n)
    a = np.zeros((n, n))
    if name == "line":
        for i in range(n - 1):
            a[i, i + 1] = a[i + 1, i] = 1.0
    elif name == "star":
        a[0, 1:] = a[1:, 0] = 1.0
    elif name == "complete":
        a = np.ones((n, n)) - np.eye(n)
    elif name == "random":
        rng = rng if rng is not None else np.random.default_rng(0)
        order = rng.permutation(n)
        for k in range(1, n):  # random spanning tree keeps it connected
            j = order[rng.integers(0, k)]
            a[order[k], j] = a[j, order[k]] = 1.0
        extra = np.triu(rng.random((n, n)) < edge_prob, 1)
        a = np.maximum(a, extra + extra.T)
    else:
        raise GraphError(f"graph: unknown preset {name!r}; expected one of {list(PRESETS)}, "
                         "an (N, N) adjacency array or a networkx.Graph")
    return a


def make_graph(graph="paper", n_followers: int | None = None, leader_links=None,
               rng: np.random.Generator | None = None, seed: int | None = None) -> Graph:
    """Build a :class:`Graph`.

    Parameters
    ----------
    graph : str, array_like (N, N), networkx.Graph or Graph
        A preset name (``"paper"``, ``"line"``, ``"ring"``, ``"star"``, ``"complete"``,
        ``"random"``), an adjacency matrix, or a networkx graph (nodes in sorted order,
        edge attribute ``"weight"``, default 1).
    n_followers : int, optional
        Number of followers for presets (default 5, the paper's).
    leader_links : array_like (N,), optional
        Leader weights ``b``. Default: only the first follower hears the leader with
        weight 1 (for ``"star"``, the first follower is the hub).
    rng, seed :
        Randomness for the ``"random"`` preset (an RNG wins over a seed).
    """
    if isinstance(graph, Graph):
        if leader_links is None:
            return graph
        return Graph(graph.adjacency, leader_links, graph.name)
    name = "custom"
    if n_followers is not None:
        try:
            n_followers = check_int("n_followers", n_followers, 1, MAX_FOLLOWERS, allow_float=True)
        except ConfigError as exc:
            raise GraphError(str(exc)) from None
    if isinstance(graph, str):
        name = graph
        n = 5 if n_followers is None else n_followers
        if graph == "paper" and n != 5:
            raise GraphError("n_followers: the 'paper' graph has exactly 5 followers; use 'ring'")
        if rng is None and seed is not None:
            rng = np.random.default_rng(seed)
        adjacency = preset_adjacency(graph, n, rng)
    elif type(graph).__module__.startswith("networkx"):
        import networkx as nx

        nodes = sorted(graph.nodes())
        adjacency = nx.to_numpy_array(graph, nodelist=nodes, weight="weight")
    else:
        adjacency = graph
        if isinstance(adjacency, (numbers.Number, np.number, bool, np.bool_)) or adjacency is None:
            raise GraphError(f"graph: expected a preset name, an adjacency array or a "
                             f"networkx.Graph, got {graph!r}")
    adjacency = check_array("graph", adjacency, (None, None))
    if n_followers is not None and not isinstance(graph, str) and adjacency.shape[0] != n_followers:
        raise GraphError(f"n_followers: {n_followers} does not match the graph's "
                         f"{adjacency.shape[0]} followers")
    if leader_links is None:
        leader_links = np.zeros(adjacency.shape[0])
        if adjacency.shape[0]:
            leader_links[0] = 1.0
    return Graph(adjacency, leader_links, name)
