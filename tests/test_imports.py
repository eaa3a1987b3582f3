"""The package's floors, read from its source (no import is run): the import graph of its
modules has no cycle, the library (``lfdo_env/``) never imports the applications
(``baselines/``, installed as ``lfdo_env.baselines``), the core imports nothing outside
``lfdo_env/core/``, and an import of the project's own modules inside a function is rare
and says why (an optional extra, or a comment).

Every ``import`` statement counts, at module level or inside a function (an import inside
a function still closes a cycle, only later); those under ``if TYPE_CHECKING:`` do not (they
never run). An edge goes to the module named (``from .pkg import name`` to ``pkg``, or to
``pkg.name`` where that is a module)."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ((ROOT / "lfdo_env", "lfdo_env"), (ROOT / "baselines", "lfdo_env.baselines"))
MAX_INNER = 60
"""The most imports of the project's own modules made inside functions (issue 28)."""


def _modules() -> dict:
    """``{dotted name: (path, is_package)}`` of every module of the package."""
    out = {}
    for base, pkg in PACKAGES:
        for p in sorted(base.rglob("*.py")):
            parts = list(p.relative_to(base).with_suffix("").parts)
            is_pkg = parts[-1] == "__init__"
            if is_pkg:
                parts = parts[:-1]
            out[".".join([pkg] + parts)] = (p, is_pkg)
    return out


MODULES = _modules()


def _known(name: str | None) -> str | None:
    """The longest prefix of ``name`` that is one of the package's modules."""
    while name and name not in MODULES:
        name = name.rpartition(".")[0]
    return name or None


def _targets(mod: str, is_pkg: bool, node) -> list:
    if isinstance(node, ast.Import):
        return [_known(a.name) for a in node.names]
    if node.level:
        base = mod.split(".") if is_pkg else mod.split(".")[:-1]
        base = base[:len(base) - (node.level - 1)]
        target = ".".join(base + ([node.module] if node.module else []))
    else:
        target = node.module
    return [_known(f"{target}.{a.name}") if f"{target}.{a.name}" in MODULES else _known(target)
            for a in node.names]


def _imports() -> list:
    """``(module, target, line, in_function, commented)`` for every import of one of the
    package's own modules, outside ``if TYPE_CHECKING:``."""
    found = []
    for mod, (path, is_pkg) in MODULES.items():
        src = path.read_text()
        lines = src.splitlines()
        tree = ast.parse(src)
        parents = {c: n for n in ast.walk(tree) for c in ast.iter_child_nodes(n)}
        for node in ast.walk(tree):
            if not isinstance(node, (ast.Import, ast.ImportFrom)):
                continue
            up, in_function, typing_only = parents.get(node), False, False
            while up is not None:
                in_function |= isinstance(up, (ast.FunctionDef, ast.AsyncFunctionDef))
                typing_only |= isinstance(up, ast.If) and "TYPE_CHECKING" in ast.unparse(up.test)
                up = parents.get(up)
            if typing_only:
                continue
            span = lines[node.lineno - 2:node.end_lineno]  # the line above too
            commented = any("#" in line for line in span)
            for t in _targets(mod, is_pkg, node):
                if t is not None and t != mod:
                    found.append((mod, t, node.lineno, in_function, commented))
    return found


IMPORTS = _imports()


def _cycles(edges) -> list:
    """The strongly connected components of more than one module (Tarjan)."""
    graph: dict = {m: set() for m in MODULES}
    for a, b, *_ in edges:
        graph[a].add(b)
    index, low, stack, on, out, counter = {}, {}, [], set(), [], [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in MODULES:
        if v not in index:
            visit(v)
    return out


def test_the_analysis_sees_the_package():
    assert "lfdo_env.core.system" in MODULES and "lfdo_env.baselines.evaluation.cli" in MODULES
    assert ("lfdo_env.envs.parallel", "lfdo_env.core.system") in {(a, b) for a, b, *_ in IMPORTS}


def test_a_cycle_is_found_where_there_is_one():
    assert _cycles([("lfdo_env.envs.parallel", "lfdo_env.registry", 1, False, False),
                    ("lfdo_env.registry", "lfdo_env.envs.parallel", 1, True, False)]) == \
        [["lfdo_env.envs.parallel", "lfdo_env.registry"]]


def test_the_import_graph_has_no_cycle():
    assert _cycles(IMPORTS) == []


def test_the_library_never_imports_the_applications():
    up = [(a, b, line) for a, b, line, *_ in IMPORTS
          if not a.startswith("lfdo_env.baselines") and b.startswith("lfdo_env.baselines")]
    assert up == []


def test_the_core_imports_nothing_outside_it():
    out = [(a, b, line) for a, b, line, *_ in IMPORTS
           if a.startswith("lfdo_env.core") and not b.startswith("lfdo_env.core")]
    assert out == []


FLOORS = (
    ("lfdo_env.core",),
    ("lfdo_env.errors", "lfdo_env.shipped", "lfdo_env.theory", "lfdo_env.plotting"),
    ("lfdo_env.classical",),
    ("lfdo_env.registry",),
    ("lfdo_env.envs", "lfdo_env.simulation"),
    ("lfdo_env.metrics", "lfdo_env.checkpoints", "lfdo_env.integrations",
     "lfdo_env.leader_follower_v0", "lfdo_env.leader_follower_v1"),
    ("lfdo_env",),
    ("lfdo_env.baselines",),
)
"""The floors of the package, bottom first (CONTRIBUTING.md, "Floors"): a module imports
only from its own floor or below."""


def _floor(mod: str) -> int:
    best = max((len(p), i) for i, names in enumerate(FLOORS) for p in names
               if mod == p or mod.startswith(p + "."))
    return best[1]


def test_every_module_has_a_floor():
    assert _floor("lfdo_env.core.system") == 0 and _floor("lfdo_env.baselines.sweep") == 7
    assert _floor("lfdo_env") == 6 and _floor("lfdo_env.envs.options") == 4


def test_floors_only_look_down():
    up = sorted({(a, b) for a, b, *_ in IMPORTS if _floor(b) > _floor(a)})
    assert up == []


def test_imports_inside_functions_are_few_and_say_why():
    inner = {(a, line): commented for a, _, line, in_function, commented in IMPORTS
             if in_function}
    silent = sorted(k for k, commented in inner.items() if not commented)
    assert silent == [], ("an import of the package inside a function needs a comment "
                          "(which optional extra, or why not at the top)")
    assert len(inner) <= MAX_INNER
