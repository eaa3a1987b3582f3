"""Communication graphs: followers' weighted adjacency ``A`` plus leader links ``b``.

The paper's notation (section "Preliminaries"): ``L`` is the followers' Laplacian,
``B = diag(b_1, ..., b_N)`` the leader adjacency, and ``H = L + B`` must be positive
definite, which holds iff the leader (vertex 0) is globally reachable (Lemma
``H-notation``). Every follower is indexed from 0 here (follower ``i`` of the paper is
row ``i - 1``).

The paper's graph is undirected (``A`` symmetric). ``directed=True`` (opt-in, outside the
paper's theory) reads row ``i`` of ``A`` as what follower ``i`` receives: ``a_ij > 0``
means "i hears j with weight a_ij". ``L = diag(A 1) - A`` then weighs in-neighbours and
``H = L + B`` is no longer symmetric; the leader must reach every follower through a
directed spanning tree (leader -> i when ``b_i > 0``, j -> i when ``a_ij > 0``), which
makes ``H`` a nonsingular M-matrix (eigenvalues with positive real parts), but not
positive definite in general.
"""

from __future__ import annotations

import numbers
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from .errors import ConfigError, GraphError, check_array, check_int, unknown_name

PRESETS = ("paper", "line", "ring", "star", "complete", "random")
MAX_FOLLOWERS = 10_000
"""Most followers a graph may have (more is a GraphError naming ``n_followers``)."""


@dataclass(frozen=True, eq=False)
class Graph:
    """A validated leader-follower communication graph.

    Attributes
    ----------
    adjacency : ndarray (N, N)
        Non-negative follower weights ``a_ij`` with zero diagonal; symmetric unless
        ``directed`` (then row ``i`` lists what follower ``i`` hears).
    leader_links : ndarray (N,)
        Leader weights ``b_i`` (``> 0`` iff follower ``i`` hears the leader).
    name : str
        Preset name or ``"custom"``.
    directed : bool
        Read ``adjacency`` as a digraph (default False: it must be symmetric).
    """

    adjacency: np.ndarray
    leader_links: np.ndarray
    name: str = "custom"
    directed: bool = False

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
        if not isinstance(self.directed, (bool, np.bool_)):
            raise GraphError(f"directed: expected True or False, got {self.directed!r}")
        directed = bool(self.directed)
        with np.errstate(over="ignore"):  # np.allclose(a, a.T, rtol=0, atol=1e-12), in
            # one temporary instead of its five (seconds at 10,000 followers)
            asymmetric = not directed and not (np.abs(a - a.T) <= 1e-12).all()
        if asymmetric:
            raise GraphError("graph: adjacency must be symmetric (the follower graph is "
                             "undirected; pass directed=True to read row i as what follower "
                             "i hears)")
        b = check_array("leader_links", self.leader_links, (n,), nonneg=True)
        if not isinstance(self.name, str):
            raise GraphError(f"graph: the graph's name must be a string, got {self.name!r}")
        if not np.any(b > 0):
            raise GraphError("leader_links: at least one follower must be linked to the leader")
        with np.errstate(over="ignore", invalid="ignore"):  # overflow is refused just below
            a = a.copy() if directed else (a + a.T) / 2
            # H = L + B is finite iff a and its diagonal, the degrees plus b, are
            # (checked without building the N x N H: that is h_matrix's, on demand)
            finite = np.isfinite(a).all() and np.isfinite(a.sum(axis=1) + b).all()
        if not finite:
            raise GraphError("graph: the weights are too large (H = L + B overflows float64)")
        # Reachability is structural (a graph search), not numerical: with extreme but
        # valid weights (a leader link of 1e10) the smallest eigenvalue of H is lost in
        # the round-off of the largest. The eigenvalues are kept for reporting.
        unreached = sorted(set(range(n)) - _reachable(a, b))
        if unreached and directed:
            raise GraphError(
                "graph: the leader does not reach every follower through a directed "
                f"spanning tree; followers {[i + 1 for i in unreached]} (1-based) hear no "
                "chain of followers that starts at a leader-linked follower (row i of the "
                "adjacency lists what follower i hears)"
            )
        if unreached:
            raise GraphError(
                "graph: the leader is not globally reachable (H = L + B is not positive "
                f"definite); followers {[i + 1 for i in unreached]} (1-based) have no path "
                "to a leader-linked follower"
            )
        a.setflags(write=False)
        b = b.copy()
        b.setflags(write=False)
        object.__setattr__(self, "adjacency", a)
        object.__setattr__(self, "leader_links", b)
        object.__setattr__(self, "directed", directed)

    @cached_property
    def _eig(self) -> np.ndarray:
        """The eigenvalues of a symmetric H, ascending: computed on first use (O(N^3): a
        10,000-follower graph is built in seconds and its spectrum costs minutes only
        where it is read)."""
        return np.linalg.eigvalsh(self.h_matrix)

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
        """``H = L + B`` (N, N): positive definite if undirected; a nonsingular M-matrix
        (not symmetric) if ``directed``."""
        return self.laplacian + self.leader_matrix

    @property
    def lambda_min(self) -> float:
        """Smallest eigenvalue of ``H`` (``underline{lambda}(H)`` in the paper).

        Undefined for a directed graph (``H`` is not symmetric; the paper's bounds use
        ``H``'s symmetric spectrum): a GraphError naming ``directed``. See
        :attr:`eigenvalues` for the digraph's complex spectrum."""
        if self.directed:
            raise GraphError("directed: lambda_min(H) is the smallest eigenvalue of a "
                             "symmetric H; for a directed graph H = L + B is not symmetric "
                             "(use Graph.eigenvalues, complex, sorted by real part)")
        return float(self._eig[0])

    @property
    def eigenvalues(self) -> np.ndarray:
        """Eigenvalues of ``H``: real and ascending if undirected; if ``directed``,
        complex, sorted by real part (then imaginary), all with positive real part."""
        if self.directed:
            ev = np.linalg.eigvals(self.h_matrix)
            return ev[np.lexsort((ev.imag, ev.real))]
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

    @cached_property
    def elimination_work(self) -> int:
        """Multiply-adds of one Gaussian elimination without pivoting, in follower order,
        of an N x N matrix with H's pattern, inside its envelope (where that elimination
        fills): ``sum_k (a_k + 1)^2``, ``a_k`` the followers beyond k with a link to k or
        to one before it. It is the cost of one linear solve of the semi-implicit
        integrator's implicit u0 step (:func:`lfdo_env.core.observers.active_set_solve`):
        about 9 N on a ring, 4 N on a line, N^3 / 3 on a complete graph and on a star
        whose hub is follower 0 (with its hub last: about 4 N)."""
        n = self.n
        idx, w = self.padded_neighbors
        rows, cols = np.nonzero(w > 0)
        nbr = idx[rows, cols]
        first = np.arange(n)
        np.minimum.at(first, rows, nbr)  # row i's lowest column
        np.minimum.at(first, nbr, rows)  # column j's lowest row
        i = np.arange(n)
        reach = first < i
        active = np.cumsum(np.bincount(first[reach], minlength=n)
                           - np.bincount(i[reach], minlength=n))
        return int(np.sum((active + 1) ** 2))

    def edges(self) -> list[tuple[int, int]]:
        """Follower edges (0-based): undirected, ``(i, j)`` with ``i < j``; directed,
        every ``(i, j)`` with ``a_ij > 0`` (follower i hears follower j)."""
        i, j = np.nonzero(self.adjacency if self.directed else np.triu(self.adjacency))
        return list(zip(i.tolist(), j.tolist(), strict=False))

    def __repr__(self) -> str:
        if self.directed:
            return (f"Graph(name={self.name!r}, n={self.n}, directed=True, "
                    f"edges={len(self.edges())}, leader_links={self.leader_links.tolist()})")
        return (f"Graph(name={self.name!r}, n={self.n}, edges={len(self.edges())}, "
                f"leader_links={self.leader_links.tolist()}, lambda_min={self.lambda_min:.4g})")


def _reachable(a: np.ndarray, b: np.ndarray) -> set:
    """Followers the leader reaches: from the leader-linked ones along j -> i when
    ``a_ij > 0`` (i hears j). For a symmetric ``a`` that is plain connectivity."""
    seen = set(np.flatnonzero(b > 0).tolist())
    frontier = list(seen)
    while frontier:
        j = frontier.pop()
        for i in np.flatnonzero(a[:, j] > 0).tolist():
            if i not in seen:
                seen.add(i)
                frontier.append(i)
    return seen


def orient(adjacency, leader_links, rng: np.random.Generator | None = None) -> np.ndarray:
    """A directed version of an undirected (symmetric) adjacency that keeps the leader
    reaching every follower: a breadth-first spanning forest from the leader-linked
    followers is oriented away from them (the child hears its parent), and every other
    edge keeps one direction: drawn at random (fair coin, from ``rng``) or, without an
    RNG, from the follower nearer the leader (fewer hops; ties: the lower index) to the
    farther. Weights are kept. Followers the undirected graph does not connect stay
    unreached (and :class:`Graph` refuses them)."""
    a = np.asarray(adjacency, float)
    n = a.shape[0]
    depth = np.full(n, -1)
    parent = np.full(n, -1)
    order = list(np.flatnonzero(np.asarray(leader_links) > 0))
    depth[order] = 0
    k = 0
    while k < len(order):
        j = order[k]
        k += 1
        for i in np.flatnonzero(a[j] > 0):
            if depth[i] < 0:
                depth[i] = depth[j] + 1
                parent[i] = j
                order.append(i)
    out = np.zeros_like(a)
    for i, j in zip(*np.nonzero(np.triu(a, 1)), strict=False):
        if parent[j] == i:
            out[j, i] = a[j, i]  # j hears its parent i
        elif parent[i] == j:
            out[i, j] = a[i, j]
        else:
            if rng is not None:
                first = bool(rng.random() < 0.5)
            else:
                first = (depth[i], i) <= (depth[j], j)  # i nearer: j hears i
            if first:
                out[j, i] = a[j, i]
            else:
                out[i, j] = a[i, j]
    return out


def random_digraph(n: int, rng: np.random.Generator, arc_prob: float = 0.2,
                   weights: tuple | None = None) -> tuple:
    """A random digraph on ``n`` followers with a directed spanning tree rooted at the
    leader and at least one directed cycle: ``(adjacency, leader_links)``, unit weights,
    row i = what follower i hears.

    Draws, in order: a permutation ``p`` of the followers (``rng.permutation(n)``); the
    leader links ``p[0]`` alone (weight 1); for k = 1..n-1 follower ``p[k]`` hears
    ``p[j]``, ``j = rng.integers(0, k)`` (a random arborescence from ``p[0]``, so the
    leader reaches everyone); ``p[0]`` hears ``p[n-1]`` (this closes the cycle through
    the tree path from ``p[0]`` to ``p[n-1]``, n >= 2); then every other ordered pair
    ``i != j`` gets the arc "i hears j" where ``rng.random((n, n))[i, j] < arc_prob``.
    ``weights=(lo, hi)``: last, every weight (the arcs' and the leader link's) is drawn
    U(lo, hi), ``rng.uniform(lo, hi, size=(n + 1, n))`` (row n: the leader links; one
    weight per entry, used where there is a link). The cycles make ``H = L + B``
    non-normal, often with complex eigenvalues (whose real parts stay positive: ``H`` is
    a nonsingular M-matrix)."""
    perm = rng.permutation(n)
    links = np.zeros(n)
    links[perm[0]] = 1.0
    a = np.zeros((n, n))
    for k in range(1, n):
        a[perm[k], perm[rng.integers(0, k)]] = 1.0
    if n > 1:
        a[perm[0], perm[n - 1]] = 1.0
    r = rng.random((n, n))
    for i in range(n):
        for j in range(n):
            if i != j and a[i, j] == 0.0 and r[i, j] < arc_prob:
                a[i, j] = 1.0
    if weights is not None:
        w = rng.uniform(weights[0], weights[1], size=(n + 1, n))
        a = a * w[:n]
        links = links * w[n]
    return a, links


def _ring(n: int) -> np.ndarray:
    a = np.zeros((n, n))
    if n == 2:
        a[0, 1] = a[1, 0] = 1.0
    elif n > 2:
        for i in range(n):
            a[i, (i + 1) % n] = a[(i + 1) % n, i] = 1.0
    return a


def directed_preset(name: str, n: int, leader_links, rng: np.random.Generator | None = None,
                    edge_prob: float = 0.3) -> np.ndarray:
    """Unit-weight adjacency of the directed version of a preset (row i: what i hears).

    - ``"paper"``, ``"ring"``: the directed cycle 1 -> 2 -> ... -> N -> 1 (follower i
      hears follower i - 1), strongly connected, so any leader link reaches everyone;
    - ``"line"``: the chain 1 -> 2 -> ... -> N (follower i hears i - 1), led from the
      first follower (the default leader link);
    - ``"star"``: every leaf hears the hub (follower 1), the hub hears nobody;
    - ``"complete"``: every follower hears every other (the same as undirected);
    - ``"random"``: the undirected random graph (same draws as undirected) oriented by
      :func:`orient` from the leader-linked followers, its other edges each given a
      random direction (more draws from the same RNG).
    """
    a = np.zeros((n, n))
    if name in ("paper", "ring"):
        for i in range(n):
            if n > 1:
                a[i, (i - 1) % n] = 1.0
        return a
    if name == "line":
        for i in range(1, n):
            a[i, i - 1] = 1.0
        return a
    if name == "star":
        a[1:, 0] = 1.0
        return a
    if name == "complete":
        return preset_adjacency(name, n)
    if name == "random":
        rng = rng if rng is not None else np.random.default_rng(0)
        return orient(preset_adjacency(name, n, rng, edge_prob), leader_links, rng)
    return preset_adjacency(name, n, rng, edge_prob)  # raises the unknown-preset error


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
        raise GraphError(unknown_name("graph", name, list(PRESETS), "preset",
                                      also=", an (N, N) adjacency array or a networkx.Graph"))
    return a


def make_graph(graph="paper", n_followers: int | None = None, leader_links=None,
               rng: np.random.Generator | None = None, seed: int | None = None,
               directed: bool = False) -> Graph:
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
    directed : bool
        Read the adjacency as a digraph (row i: what follower i hears); a preset then
        means its directed version (:func:`directed_preset`); a networkx ``DiGraph``
        gives ``a_ij`` = weight of the edge j -> i. A Graph keeps its own ``directed``
        unless this is True.
    """
    if not isinstance(directed, (bool, np.bool_)):
        raise GraphError(f"directed: expected True or False, got {directed!r}")
    if isinstance(graph, Graph):
        if leader_links is None and (graph.directed or not directed):
            return graph
        return Graph(graph.adjacency, graph.leader_links if leader_links is None else leader_links,
                     graph.name, bool(graph.directed or directed))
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
            # the exact call: a registered scenario's initial states and f_i are for its
            # 5 followers, so they are needed too (get_scenario's docstring)
            raise GraphError(f"n_followers: the 'paper' graph has exactly 5 followers; for {n} "
                             "pass another graph and, on a registered scenario, per-follower "
                             f"fields for {n}, e.g. "
                             f"graph=\"ring\", n_followers={n}, x_init=None, v_init=None, "
                             "follower_disturbances=0.1")
        if rng is None and seed is not None:
            rng = np.random.default_rng(seed)
        if directed:
            links = _default_links(n) if leader_links is None else check_array(
                "leader_links", leader_links, (n,), nonneg=True)
            adjacency = directed_preset(graph, n, links, rng)
        else:
            adjacency = preset_adjacency(graph, n, rng)
    elif type(graph).__module__.startswith("networkx"):
        import networkx as nx

        nodes = sorted(graph.nodes())
        adjacency = nx.to_numpy_array(graph, nodelist=nodes, weight="weight")
        if graph.is_directed():  # networkx: row = edge source; ours: row = receiver
            adjacency = adjacency.T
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
        leader_links = _default_links(adjacency.shape[0])
    return Graph(adjacency, leader_links, name, bool(directed))


def _default_links(n: int) -> np.ndarray:
    links = np.zeros(n)
    if n:
        links[0] = 1.0
    return links
