"""lfdo-eval and lfdo-sweep on a Ray cluster: workers that reserve CPUs, spread over the
nodes, with thread limits, and data shipped to them as Ray objects, never as driver paths.

``lfdo-eval --ray [ADDRESS]`` (:func:`run_on_ray`):

- **Sizing.** One worker (a Ray actor) per worker slot of the cluster:
  ``ray.cluster_resources()["CPU"] // cpus`` slots (``cpus`` = :data:`CPUS_PER_WORKER`
  CPUs reserved by each), at most ``--workers`` when given (a larger ``--workers`` is cut
  to the cluster, with one note) and at most one per work unit.
- **Placement.** The workers are the bundles of one placement group of strategy
  ``SPREAD``: Ray puts them on as many nodes as it can, so a two-node cluster gets work
  on both nodes. Work units go to whichever worker is free (each worker gets one as soon
  as it is up).
- **Threads.** Each worker starts with ``OMP_NUM_THREADS``, ``MKL_NUM_THREADS``,
  ``OPENBLAS_NUM_THREADS`` and ``NUMBA_NUM_THREADS`` set to the CPUs it reserves (a Ray
  runtime environment of the actor) and sets torch's and numba's thread counts to them:
  workers stacked on one node do not each use every core.
- **Data.** Every model file the episodes need (``--model PATH`` and the shipped ones,
  with their configs) is read by the driver and shipped as one Ray object
  (``ray.put`` of the bytes); a worker writes them to a folder of its own node and loads
  them from there. A worker never opens a path of the driver's machine, so ``--model
  PATH`` works when the worker's node has no such file. The work units (the episodes'
  scenario names, seeds and gains) are one Ray object too.
- **The package.** Each worker imports ``lfdo_env`` from its own node: install the same
  ``lfdo_env`` (with the ``sweep`` extra) on every node, as for any Ray application
  whose code is a package. The driver checks this before any episode: a node that
  cannot import it, or has another version, ends the run with one line naming the node.
  (Ray's ``runtime_env={"py_modules": [...]}`` given to your own ``ray.init`` before
  calling :func:`~lfdo_env.baselines.evaluate.run_jobs` is an alternative; lfdo-eval
  uses an initialised Ray as it is.)
- **Numba.** The driver compiles (or loads from its cache) the kernels before the
  progress bar, as without Ray. A node whose numba cache lacks them compiles them once
  per worker there; the driver prints one line per such node, and no worker prints the
  notice.

After a run, :data:`last_run` holds the node of each episode (``{row key: node id}``) and
one line on stderr says how many episodes ran on each node.

``lfdo-sweep --address`` (:func:`check_sweep_storage`, :func:`trial_folder`,
:func:`bring_back`): a trial's run folder lives in ``--out/trials/<name>/`` when the node
running it sees ``--out`` (a shared filesystem); a node that does not trains in a folder
of its own (under its temporary directory) and, when the trial ends, sends the run folder
(model, config, curve, checkpoints) back to the driver, which writes it to
``--out/trials/<name>/``, so ``trials.csv`` names folders the driver can read. A trial
killed on such a node loses its checkpoints there: ``--resume`` restarts it from the
start (or from that node's checkpoint if it lands there again). The driver says so in one
warning at start, naming how many nodes cannot see ``--out``.
"""

from __future__ import annotations

import hashlib
import os
import socket
import sys
import tempfile
from pathlib import Path

import lfdo_env
from lfdo_env.checkpoints import (
    atomic_write_bytes,
    atomic_write_text,
    config_path,
    load_policy,
)
from lfdo_env.core import _jit
from lfdo_env.core import kernel as kn
from lfdo_env.core._jit import needs_compile
from lfdo_env.errors import ConfigError
from lfdo_env.registry import policy_names

from .evaluation.jobs import error_row, is_learned, row_key, scenario_order
from .evaluation.policies import _CACHE, model_files
from .evaluation.worker import IMPORTS_ENV, Everything, import_user_modules, safe_group
from .rundir import LOCK_NAME

CPUS_PER_WORKER = 1
"""CPUs each lfdo-eval worker reserves (and its thread limit)."""
THREAD_VARS = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS",
               "NUMBA_NUM_THREADS")
"""The thread-count variables set in each worker's environment."""
READY_TIMEOUT = 120.0
"""Seconds to wait for the workers' placement (CPUs held by other jobs) before giving up."""
last_run: dict = {}
"""``{row key: node id}`` of the last :func:`run_on_ray` (which node ran which episode)."""
last_workers: list = []
"""The workers of the last :func:`run_on_ray`: node, pid, version and thread limits each."""


def thread_env(cpus: int) -> dict:
    """The environment variables that limit a worker's threads to ``cpus``."""
    return {v: str(int(cpus)) for v in THREAD_VARS}


def limit_threads(cpus: int) -> dict:
    """Set torch's and numba's thread counts in this process to ``cpus`` (at most numba's
    pool); returns what each is now (``None``: not installed)."""
    got = {v: os.environ.get(v) for v in THREAD_VARS}
    try:
        import numba

        numba.set_num_threads(max(1, min(int(cpus), numba.config.NUMBA_NUM_THREADS)))
        got["numba"] = numba.get_num_threads()
    except ImportError:  # pragma: no cover - numba is a core dependency
        got["numba"] = None
    try:
        import torch

        torch.set_num_threads(int(cpus))
        got["torch"] = torch.get_num_threads()
    except ImportError:
        got["torch"] = None
    return got


def cluster_slots(ray, cpus: int = CPUS_PER_WORKER) -> int:
    """Worker slots of the cluster Ray is connected to: its CPUs // ``cpus`` (at least 1
    when it has any CPU)."""
    total = float(ray.cluster_resources().get("CPU", 0.0))
    return max(1, int(total // cpus)) if total >= 1 else 0


def worker_count(slots: int, units: int, requested: int | None) -> tuple:
    """``(workers, note)``: one per slot, at most ``units`` and ``requested`` (None or 0:
    the cluster's slots); ``note`` says when ``requested`` was cut to the cluster."""
    if slots < 1:
        raise ConfigError("ray: the Ray cluster has no CPU (ray.cluster_resources() lists "
                          "none); start its nodes with --num-cpus >= 1")
    n = slots if not requested else min(requested, slots)
    note = None
    if requested and requested > slots:
        note = (f"lfdo-eval: note: {requested} workers requested (--workers, at most one "
                f"per episode) but the Ray cluster has {slots} worker slots "
                f"({CPUS_PER_WORKER} CPU each): running {slots} workers")
    return max(1, min(n, units)), note


# -- models, shipped as bytes --------------------------------------------------------------
def model_payloads(jobs) -> dict:
    """``{(policy, order, train_seed): {"name": file name, "zip": bytes, "config": bytes}}``
    for every learned policy of ``jobs`` that lfdo-eval loads from a file (shipped names and
    ``--model`` paths; not user-registered policies, whose loaders run on the worker). A
    model the driver cannot resolve is left out: its episodes report the error in their
    rows, as without Ray."""
    user = set(policy_names(("user",)))
    out: dict = {}
    for j in jobs:
        if not is_learned(j.policy) or j.policy in user:
            continue
        order = scenario_order(j.scenario)
        key = (j.policy, order, j.train_seed)
        if key in out:
            continue
        try:
            zp, config = model_files(j.policy, order, j.train_seed)  # --model NAME=PATH too
            out[key] = {"name": zp.name, "zip": zp.read_bytes(), "config": config}
        except Exception:  # the episode reports it (no shipped model, a missing file, ...)
            continue
    return out


def install_models(payloads: dict, folder: Path) -> dict:
    """Write ``payloads`` (:func:`model_payloads`) under ``folder`` (one sub-folder each,
    the zip with its config beside it, as :func:`~lfdo_env.checkpoints.config_path`
    expects); returns ``{key: local zip path}``."""
    paths = {}
    for i, (key, p) in enumerate(sorted(payloads.items(), key=lambda kv: repr(kv[0]))):
        d = folder / str(i)
        d.mkdir(parents=True, exist_ok=True)
        zp = d / Path(p["name"]).name
        zp.write_bytes(p["zip"])
        config_path(zp).write_bytes(p["config"])
        paths[key] = zp
    return paths


# -- the workers ---------------------------------------------------------------------------
class EpisodeWorker:
    """One lfdo-eval worker (made a Ray actor by :func:`_worker_class`): thread limits,
    the user's modules, the shipped models; runs work units."""

    def __init__(self, cpus: int, modules: list, payloads: dict):
        self.cpus = int(cpus)
        self.threads = limit_threads(self.cpus)
        self.fresh = self._needs_compile()
        _jit._announced = Everything()  # the driver announces per node
        import_user_modules(list(modules))
        self._dir = tempfile.TemporaryDirectory(prefix="lfdo-eval-models-")
        self.models = install_models(payloads, Path(self._dir.name))

    @staticmethod
    def _needs_compile() -> bool:
        return any(needs_compile(k) for k in (kn.observe, kn.advance_serial))

    def info(self) -> dict:
        import ray

        return {"node": ray.get_runtime_context().get_node_id(), "host": socket.gethostname(),
                "ip": ray.util.get_node_ip_address(), "pid": os.getpid(),
                "version": lfdo_env.__version__, "threads": self.threads,
                "compiles": self.fresh}

    def _load(self, jobs) -> None:
        """Load the shipped models these jobs need into lfdo-eval's per-process cache,
        from this node's copies (the rows name the driver's path as their policy)."""
        for j in jobs:
            key = (j.policy, scenario_order(j.scenario), j.train_seed)
            if key in self.models and key not in _CACHE:
                _CACHE[key] = load_policy(str(self.models[key]), key[1], None)

    def run(self, units: list, i: int) -> tuple:
        """``(node id, rows)`` of work unit ``i`` of ``units`` (a tuple of jobs)."""
        import ray

        jobs = units[i]
        try:
            self._load(jobs)
        except Exception:  # the episodes report it in their rows
            pass
        return ray.get_runtime_context().get_node_id(), safe_group(jobs)

    def side(self, func, args) -> tuple:
        import ray

        return ray.get_runtime_context().get_node_id(), func(*args)


def _worker_class(ray):
    return ray.remote(EpisodeWorker)


def _init(ray, address: str, workers):
    """``ray.init`` for lfdo-eval; returns whether this call started it."""
    if ray.is_initialized():
        return False
    if address == "local":
        ray.init(num_cpus=workers or os.cpu_count() or 1, include_dashboard=False,
                 log_to_driver=False)
    else:
        ray.init(address=address, log_to_driver=False)
    return True


def start_workers(ray, n: int, modules: list, payloads_ref, cpus: int = CPUS_PER_WORKER):
    """``(placement group, actors, infos)``: ``n`` workers, one per bundle of a SPREAD
    placement group, each reserving ``cpus`` CPUs with its thread limits; ``infos`` per
    worker (node, threads, version). A worker that cannot start (no lfdo_env on its node,
    another version) is a ``ConfigError`` naming the node."""
    from ray.util.placement_group import placement_group, remove_placement_group
    from ray.util.scheduling_strategies import PlacementGroupSchedulingStrategy

    pg = placement_group([{"CPU": cpus}] * n, strategy="SPREAD")
    try:
        ray.get(pg.ready(), timeout=READY_TIMEOUT)
    except Exception:
        remove_placement_group(pg)
        raise ConfigError(f"ray: {n} workers of {cpus} CPU could not be placed on the cluster "
                          f"in {READY_TIMEOUT:.0f} s (its CPUs are held by other jobs?); "
                          f"ray.available_resources() = {ray.available_resources()}") from None
    cls = _worker_class(ray)
    actors = [cls.options(num_cpus=cpus, runtime_env={"env_vars": thread_env(cpus)},
                          scheduling_strategy=PlacementGroupSchedulingStrategy(
                              pg, placement_group_bundle_index=i)).remote(
                                  cpus, modules, payloads_ref) for i in range(n)]
    try:
        infos = ray.get([a.info.remote() for a in actors])
    except Exception as exc:
        remove_placement_group(pg)
        raise ConfigError("ray: a worker could not start lfdo_env on its node "
                          f"({type(exc).__name__}: {str(exc).strip().splitlines()[-1]}); "
                          "install the same lfdo_env (pip install 'lfdo_env[sweep]') on "
                          "every node of the cluster") from None
    bad = [i for i in infos if i["version"] != lfdo_env.__version__]
    if bad:
        remove_placement_group(pg)
        raise ConfigError(f"ray: node {bad[0]['ip']} runs lfdo_env {bad[0]['version']}, the "
                          f"driver {lfdo_env.__version__}; install the same version on every "
                          "node")
    return pg, actors, infos


def announce_nodes(infos: list) -> None:
    """One line per node whose numba cache lacks the kernels (its workers compile them)."""
    seen = set()
    for i in infos:
        if i["compiles"] and i["node"] not in seen:
            seen.add(i["node"])
            k = sum(j["node"] == i["node"] for j in infos)
            print(f"lfdo_env: node {i['ip']} ({i['host']}) compiles the simulation kernels "
                  f"with numba ({k} worker{'s' if k > 1 else ''} there; first use on that "
                  "node, a few seconds, cached there for later runs)", file=sys.stderr,
                  flush=True)


def run_on_ray(address: str, workers, groups: list, take, side=None, modules=None):
    """Run the work units ``groups`` on Ray (``"local"``: a Ray started here; else
    ``ray.init(address=...)``; an initialised Ray is used as it is): ``take(rows)`` as each
    unit finishes; ``side`` = ``(func, args)`` run once on a worker beside them, its
    result returned. A worker lost mid-run (its node died) turns its unit into error rows
    (``--resume`` runs them again) and the others go on."""
    import ray

    global last_run, last_workers
    if modules is None:
        modules = [m for m in os.environ.get(IMPORTS_ENV, "").split(",") if m]
    started = _init(ray, address, workers)
    pg = None
    try:
        n, note = worker_count(cluster_slots(ray), len(groups) + (1 if side else 0), workers)
        if note:
            print(note, file=sys.stderr)
        payloads = ray.put(model_payloads([j for g in groups for j in g]))
        units = ray.put(list(groups))
        pg, actors, infos = start_workers(ray, n, list(modules), payloads)
        last_workers = infos
        announce_nodes(infos)
        todo = list(range(len(groups)))
        pending = {}  # ref -> (actor index, unit index or None for the side task)
        free = list(range(n))
        nodes: dict = {}
        extra = None

        def submit(a):
            if side is not None and "side" not in nodes:
                nodes["side"] = None
                pending[actors[a].side.remote(side[0], side[1])] = (a, None)
            elif todo:
                u = todo.pop(0)
                pending[actors[a].run.remote(units, u)] = (a, u)

        while free and (todo or (side is not None and "side" not in nodes)):
            submit(free.pop(0))
        while pending:
            [ref], _ = ray.wait(list(pending), num_returns=1)
            a, u = pending.pop(ref)
            try:
                node, got = ray.get(ref)
            except ray.exceptions.RayActorError as exc:  # the worker (or its node) died
                if u is None:
                    raise
                why = RuntimeError(f"the Ray worker running it died ({type(exc).__name__})")
                take([error_row(j, why) for j in groups[u]])
                continue  # that worker gets nothing more
            if u is None:
                nodes["side"], extra = node, got
            else:
                for r in got:
                    nodes[row_key(r)] = node
                take(got)
            submit(a)
        last_run = {k: v for k, v in nodes.items() if k != "side"}
        _print_spread(last_run, infos)
        return extra
    finally:
        if pg is not None:
            from ray.util.placement_group import remove_placement_group

            remove_placement_group(pg)
        if started:
            ray.shutdown()


def _print_spread(nodes: dict, infos: list) -> None:
    ip = {i["node"]: i["ip"] for i in infos}
    count: dict = {}
    for n in nodes.values():
        count[n] = count.get(n, 0) + 1
    per = ", ".join(f"{ip.get(n, '?')} {n[:8]}: {c}" for n, c in sorted(count.items()))
    print(f"lfdo-eval: ray: {len(nodes)} episodes on {len(count)} node"
          f"{'s' if len(count) != 1 else ''} ({per}), {len(infos)} workers of "
          f"{CPUS_PER_WORKER} CPU", file=sys.stderr)


# -- lfdo-sweep without shared storage -------------------------------------------------------
MARKER = ".lfdo-sweep-marker"
"""The file in ``--out`` by which a node tells whether it sees the driver's ``--out``."""


def sweep_token(out) -> str:
    """The token of a sweep's ``--out`` (this machine and the resolved path): what
    :data:`MARKER` holds, the same on ``--resume``."""
    return hashlib.sha256(f"{socket.gethostname()}:{Path(out).resolve()}".encode()).hexdigest()[:16]


def _sees(out: str, token: str) -> bool:
    """Whether this process's filesystem holds the driver's ``--out`` (its marker)."""
    try:
        return (Path(out) / MARKER).read_text() == token
    except OSError:
        return False


def collector_name(token: str) -> str:
    return f"lfdo-sweep-collector-{token}"


def unseen_nodes(ray, out, token: str) -> tuple:
    """``(unseen, alive)``: the alive nodes of the cluster (with CPUs) on which a task
    does not find ``out``'s marker holding ``token``, and how many nodes there are."""
    from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

    nodes = [n for n in ray.nodes() if n.get("Alive") and n.get("Resources", {}).get("CPU")]
    sees = ray.remote(num_cpus=0)(_sees)
    refs = [sees.options(scheduling_strategy=NodeAffinitySchedulingStrategy(
        n["NodeID"], soft=False)).remote(str(out), token) for n in nodes]
    return [n for n, ok in zip(nodes, ray.get(refs), strict=False) if not ok], len(nodes)


def storage_warning(unseen: int, alive: int, out, storage) -> str:
    """The warning lfdo-sweep prints when ``unseen`` of ``alive`` nodes cannot see ``out``."""
    tune = storage or f"{out}/tune, on this machine"
    return (f"lfdo-sweep: warning: {unseen} of {alive} Ray nodes cannot see --out {out} (no "
            "shared filesystem): trials that run there train in a folder of their own node "
            "and send their run folder back here, to --out/trials/<name>/, when they end "
            "(trials.csv names it); a trial that cannot send it back says so in trials.csv's "
            "run_dir; checkpoints of a trial killed there stay on that node, so --resume "
            f"restarts it from the start. Tune's own state is in {tune} (--storage URI puts "
            "it on storage every node reaches)")


class RunCollector:
    """Made a Ray actor on the driver's node by :func:`start_collector`: writes run
    folders sent by trials on nodes without shared storage into ``--out/trials/``."""

    def __init__(self, trials_dir: str):
        self.root = Path(trials_dir).resolve()

    def put(self, run_dir: str, files: dict) -> str:
        dest = Path(run_dir).resolve()
        if dest.parent != self.root:
            raise ValueError(f"run_dir: {run_dir!r} is not a folder of {str(self.root)!r}")
        for rel, data in files.items():
            r = Path(rel)
            if r.is_absolute() or ".." in r.parts:
                raise ValueError(f"files: {rel!r} is not a path inside the run folder")
            (dest / r).parent.mkdir(parents=True, exist_ok=True)
            atomic_write_bytes(dest / r, data)
        return str(dest)


def start_collector(ray, out, token: str):
    """The :class:`RunCollector` of this sweep, pinned to this (the driver's) node."""
    from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

    here = ray.get_runtime_context().get_node_id()
    return ray.remote(RunCollector).options(
        name=collector_name(token), num_cpus=0, get_if_exists=True,
        scheduling_strategy=NodeAffinitySchedulingStrategy(here, soft=False)).remote(
            str(Path(out).resolve() / "trials"))


_collectors: dict = {}


def check_sweep_storage(ray, out, storage=None) -> int:
    """lfdo-sweep on a cluster: write ``out``'s marker, start the run collector and print
    :func:`storage_warning` if some node cannot see ``out``; returns how many cannot."""
    token = sweep_token(out)
    atomic_write_text(Path(out) / MARKER, token)
    _collectors[token] = start_collector(ray, out, token)  # held: alive while Ray is
    unseen, alive = unseen_nodes(ray, out, token)
    if unseen:
        print(storage_warning(len(unseen), alive, out, storage), file=sys.stderr, flush=True)
    return len(unseen)


def trial_folder(p: dict) -> Path:
    """Where a training trial writes its run: ``p["run_dir"]`` when this node sees the
    driver's ``--out`` (its marker holds ``p["token"]``; or the trial predates the token),
    else a folder of this node's temporary directory."""
    run = Path(p["run_dir"])
    token = p.get("token")  # the driver's (sweep_token); absent in a sweep made before it
    if token is None or _sees(str(run.parent.parent), token):
        return run
    return Path(tempfile.gettempdir()) / "lfdo-sweep" / token / run.name


def bring_back(p: dict, folder: Path) -> str | None:
    """Send the run ``folder`` of a trial that ran away from ``--out`` to the driver's
    collector (:class:`RunCollector`); None when it is there (or was ``--out``'s already),
    else the line for trials.csv's ``run_dir``: where it stayed, and why."""
    run = Path(p["run_dir"])
    if Path(folder) == run:
        return None

    try:
        import ray

        files = {str(f.relative_to(folder)): f.read_bytes() for f in sorted(folder.rglob("*"))
                 if f.is_file() and f.name != LOCK_NAME}
        coll = ray.get_actor(collector_name(p["token"]))
        ray.get(coll.put.remote(str(run), files))
        return None
    except Exception as exc:
        return (f"{socket.gethostname()}:{folder} (not brought back: {type(exc).__name__}: "
                f"{str(exc).strip().splitlines()[-1] if str(exc).strip() else ''})")
