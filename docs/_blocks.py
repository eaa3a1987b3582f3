"""The generated block of a docs page, shared by the ``render_*.py`` scripts: the text
between a begin and an end marker, replaced, or checked fresh."""

from __future__ import annotations

import sys
from pathlib import Path


def replace_block(page: str, begin: str, end: str, block: str) -> str:
    """``page`` with everything from ``begin`` to ``end`` (both included) replaced by
    ``block`` (which carries the markers itself)."""
    head, rest = page.split(begin, 1)
    return head + block + rest.split(end, 1)[1]


def write_or_check(path: Path, begin: str, end: str, block: str, check: bool,
                   script: str) -> int:
    """Write ``block`` into the page at ``path``, or with ``check`` only compare: 1 (and
    a line naming ``script``) if the page is stale, else 0."""
    page = path.read_text()
    new = replace_block(page, begin, end, block)
    if check:
        if new != page:
            print(f"docs/{path.name} is stale: run python docs/{script}", file=sys.stderr)
            return 1
        return 0
    path.write_text(new)
    return 0
