"""``python tools/restructure_verifier.py ARGS``: the command of issue 35's first half (BENCHMARKS.md), now
``python tools/restructure.py --package verifier ARGS`` (``tools/restructure.py`` for trainer/ and api/ too)."""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from restructure import main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main(["--package", "verifier", *sys.argv[1:]]))
