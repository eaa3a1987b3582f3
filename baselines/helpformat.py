"""The help formatter of the command lines (``lfdo-eval``, ``lfdo-train``, ``lfdo-sweep``,
``lfdo-distill``): argparse's wraps its text with :func:`textwrap.wrap` at hyphens, so a
policy, option or file name (``residual-ppo-lqr``, ``--no-obs-integral``,
``reference-tuned.json``) could end one line and go on the next, a trap for whoever copies
it; these formatters break lines only at spaces (a word longer than the line stays whole)."""

from __future__ import annotations

import argparse
import textwrap


def _wrap(text: str, width: int) -> list:
    return textwrap.wrap(text, max(width, 1), break_on_hyphens=False, break_long_words=False)


class HelpFormatter(argparse.HelpFormatter):
    """argparse's formatter, wrapping descriptions and help texts only at spaces."""

    def _split_lines(self, text, width):
        return _wrap(self._whitespace_matcher.sub(" ", text).strip(), width)

    def _fill_text(self, text, width, indent):
        text = self._whitespace_matcher.sub(" ", text).strip()
        return "\n".join(indent + line for line in _wrap(text, width - len(indent)))


class RawDescriptionHelpFormatter(argparse.RawDescriptionHelpFormatter, HelpFormatter):
    """:class:`HelpFormatter` that prints the description and epilog as written (their
    line breaks kept), as argparse's ``RawDescriptionHelpFormatter``."""
