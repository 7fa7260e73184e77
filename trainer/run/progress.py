"""The CLI's progress display on stderr: episode, box scale, latest positivity/decrease outcomes.

On a terminal, a tqdm bar over the episodes (completed when the run converges early).  Otherwise (stderr
redirected to a file or a pipe) a few plain lines, no bar fragments: the first episode, every episode
that verified or found the verifier unavailable, about every tenth of the episode budget, and the last.
"""

from __future__ import annotations

import sys
from typing import TextIO

from tqdm import tqdm

from trainer.run.history import EpisodeRecord

PLAIN_LINES = 10
"""About how many routine lines the plain display prints over the episode budget."""


def _fmt(status: str, value: float | None) -> str:
    return status if value is None else f"{status} {value:.2e}"


def describe(r: EpisodeRecord) -> str:
    """One line for an episode; an ``unknown`` or ``unavailable`` condition brings the episode's note (why)."""
    why = r.note if r.note and ({"unknown", "unavailable"} & {r.pos_status, r.dec_status} or "robust_" in r.note) \
        else ""
    return (
        f"ep {r.episode} box {r.box_scale:.3f} pos {_fmt(r.pos_status, r.pos_violation)} "
        f"dec {_fmt(r.dec_status, r.dec_violation)} verifier {r.verifier_s:.1f}s wall {r.wall_s:.0f}s"
        + (" VERIFIED" if r.verified else "") + (f" ({why})" if why else "")
    )


class ProgressDisplay:
    """Called with each ``EpisodeRecord``; ``close()`` at the end.  ``stream``: stderr by default;
    ``tty``: whether it is a terminal (default: ask it)."""

    def __init__(self, episodes: int, stream: TextIO | None = None, tty: bool | None = None):
        self.stream = sys.stderr if stream is None else stream
        self.tty = self.stream.isatty() if tty is None else tty
        self.episodes = episodes
        self.every = max(1, -(-episodes // PLAIN_LINES))
        self.last: EpisodeRecord | None = None
        self.printed: int | None = None
        self.bar = tqdm(total=episodes, file=self.stream, unit="ep", dynamic_ncols=True) if self.tty else None

    def __call__(self, r: EpisodeRecord) -> None:
        self.last = r
        if self.bar is not None:
            self.bar.n = min(r.episode, self.bar.total)
            self.bar.set_postfix_str(describe(r))
            return
        notable = r.verified or "unavailable" in (r.pos_status, r.dec_status)
        if r.episode == 1 or notable or r.episode % self.every == 0:
            self._print(r)

    def _print(self, r: EpisodeRecord) -> None:
        print(describe(r), file=self.stream, flush=True)
        self.printed = r.episode

    def close(self) -> None:
        """Complete the bar (a run that converged early is done), or print the last episode's line."""
        if self.bar is not None:
            if self.last is not None and self.last.verified:
                self.bar.total = self.bar.n = self.last.episode
                self.bar.refresh()
            self.bar.close()
        elif self.last is not None and self.printed != self.last.episode:
            self._print(self.last)
