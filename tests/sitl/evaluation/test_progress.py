"""The stderr progress bar: drawn on a terminal, silent in pipes and logs."""
from __future__ import annotations

import io

from sitl.evaluation.progress import Progress


class Tty(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_bar_reaches_the_total_on_a_terminal():
    out = Tty()
    with Progress(4, "broad", stream=out) as bar:
        for _ in range(4):
            bar.advance()
    text = out.getvalue()
    assert text.endswith("\n")
    last = text.rstrip("\n").split("\r")[-1]
    assert last.startswith("broad [" + "#" * 28 + "] 4/4")


def test_bar_is_silent_when_not_a_terminal():
    out = io.StringIO()
    with Progress(3, "thesis", stream=out) as bar:
        bar.advance(3)
    assert out.getvalue() == ""
