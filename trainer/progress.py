"""The CLI's progress display on stderr: episode, box scale, latest positivity/decrease violations."""

from __future__ import annotations

import sys

from tqdm import tqdm

from trainer.history import EpisodeRecord


def _fmt(status: str, value: float | None) -> str:
    return status if value is None else f"{status} {value:.2e}"


class ProgressDisplay:
    """A tqdm bar over episodes (plain lines when stderr is not a terminal)."""

    def __init__(self, episodes: int):
        self.bar = tqdm(total=episodes, file=sys.stderr, unit="ep", dynamic_ncols=True, disable=not sys.stderr.isatty())
        self.tty = sys.stderr.isatty()

    def __call__(self, r: EpisodeRecord) -> None:
        text = (
            f"ep {r.episode} box {r.box_scale:.3f} pos {_fmt(r.pos_status, r.pos_violation)} "
            f"dec {_fmt(r.dec_status, r.dec_violation)} verifier {r.verifier_s:.1f}s"
            + (" VERIFIED" if r.verified else "")
        )
        if self.tty:
            self.bar.n = r.episode
            self.bar.set_postfix_str(text)
        else:
            print(text, file=sys.stderr, flush=True)

    def close(self) -> None:
        self.bar.close()
