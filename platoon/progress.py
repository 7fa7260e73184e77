"""Progress of a long loop on stderr: a tqdm bar on a terminal, a few plain lines otherwise.

A bar in a log file leaves ``\\r``-separated fragments ("0%", "82%") and never shows the end, so when the
stream is not a terminal ``StepProgress`` writes plain lines instead: one at each quarter of the run that
is reached at least ``quiet_s`` (1 s) into it, and always the last, e.g.
``dmpc on paper-100: 300/600 steps (50%), 3.1 s``.
"""

from __future__ import annotations

import sys
import time
from typing import TextIO

from tqdm import tqdm


class StepProgress:
    """Counts ``total`` steps of a loop named ``desc``; silent unless ``enabled``.

    ``stream``: where to write (default ``sys.stderr``, looked up when the progress starts); a bar when
    ``stream.isatty()``, else at most ``lines`` plain lines at evenly spaced marks: a mark reached less
    than ``quiet_s`` seconds after the start is skipped, except the last (100%), which is always written.
    """

    def __init__(self, total: int, desc: str, enabled: bool = True, stream: TextIO | None = None,
                 unit: str = "steps", lines: int = 4, quiet_s: float = 1.0):
        self.total, self.desc, self.unit, self.quiet_s = total, desc, unit, quiet_s
        self.stream = sys.stderr if stream is None else stream
        self.enabled = enabled and total > 0
        self.tty = self.enabled and _isatty(self.stream)
        self.done = 0
        self._marks = sorted({max(1, round(total * j / lines)) for j in range(1, lines + 1)})
        self._start = time.perf_counter()
        self._bar = tqdm(total=total, desc=desc, unit=unit.rstrip("s") or unit, file=self.stream,
                         leave=False, dynamic_ncols=True) if self.tty else None

    def update(self, n: int = 1) -> None:
        """``n`` more steps are done."""
        if not self.enabled:
            return
        before, self.done = self.done, min(self.total, self.done + n)
        if self._bar is not None:
            self._bar.update(self.done - before)
            return
        if not any(before < mark <= self.done for mark in self._marks):
            return
        elapsed = time.perf_counter() - self._start
        if self.done == self.total or elapsed >= self.quiet_s:
            self.stream.write(f"{self.desc}: {self.done}/{self.total} {self.unit} "
                              f"({100 * self.done // self.total}%), {elapsed:.1f} s\n")
            self.stream.flush()

    def close(self) -> None:
        """Remove the bar (a terminal) or do nothing (plain lines are already written)."""
        if self._bar is not None:
            self._bar.close()
            self._bar = None

    def __enter__(self) -> StepProgress:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _isatty(stream: TextIO) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):  # no isatty, or a closed stream
        return False
