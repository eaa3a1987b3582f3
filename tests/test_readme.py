"""Every tagged Python block of the README runs (``<!-- snippet: NAME; needs: MODULES -->``
before a ```python block). A block whose framework is not installed here is skipped; CI
runs this file again in each extra's environment."""

import importlib.util
import re
import subprocess
import sys
from pathlib import Path

import pytest

README = Path(__file__).resolve().parents[1] / "README.md"
_SNIPPET = re.compile(r"<!-- snippet: ([\w-]+); needs: ([^>]*?) -->\s*```python\n(.*?)```", re.S)


def snippets():
    return [(m.group(1), [x.strip() for x in m.group(2).split(",") if x.strip()], m.group(3))
            for m in _SNIPPET.finditer(README.read_text())]


def _installed(module: str) -> bool:
    try:
        return importlib.util.find_spec(module) is not None
    except ModuleNotFoundError:
        return False


def test_the_readme_has_its_snippets():
    names = [n for n, _, _ in snippets()]
    assert names == ["quickstart", "robustness", "sb3", "load_policy", "supersuit", "rllib", "torchrl",
                     "tianshou", "skrl"]


@pytest.mark.parametrize("name, needs, code", snippets(), ids=[s[0] for s in snippets()])
def test_snippet_runs(name, needs, code, tmp_path):
    missing = [m for m in needs if not _installed(m)]
    if missing:
        pytest.skip(f"needs {missing}")
    res = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True,
                         text=True, timeout=600)
    assert res.returncode == 0, f"{name}:\n{res.stderr[-3000:]}"
