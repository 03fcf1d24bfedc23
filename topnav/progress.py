"""Progress of long commands, on stderr, so that stdout keeps only the result.

One :class:`Progress` per command: lines (stages, planner events) and tqdm bars (frames,
steps, pairs, tasks). Bars are drawn only on a terminal; ``quiet`` silences both.
"""

from __future__ import annotations

import sys
from typing import IO, Any

from tqdm import tqdm


class Progress:
    """``progress(text)`` writes a line; ``progress.bar(...)`` opens a tqdm bar."""

    def __init__(self, quiet: bool = False, stream: IO[str] | None = None) -> None:
        self.stream = stream if stream is not None else sys.stderr
        self.quiet = quiet
        self.bars = not quiet and self.stream.isatty()

    def __call__(self, text: str) -> None:
        if not self.quiet:
            # tqdm.write keeps an open bar intact below the line.
            tqdm.write(text, file=self.stream)

    def bar(self, desc: str, total: int | None = None, unit: str = "it",
            leave: bool = False) -> Any:
        """A tqdm bar (a no-op one where bars are not drawn); close it, or use ``with``."""
        return tqdm(total=total, desc=desc, unit=f" {unit}", file=self.stream, leave=leave,
                    disable=not self.bars, dynamic_ncols=True)


def advance(bar: Any, done: int, **fields: Any) -> None:
    """Move ``bar`` to ``done`` and show ``fields`` beside it (None values left out)."""
    shown = {k: v for k, v in fields.items() if v is not None}
    if shown:
        bar.set_postfix(shown, refresh=False)
    bar.update(done - bar.n)


# What library functions report to by default: nothing (a command passes its own).
QUIET = Progress(quiet=True)
