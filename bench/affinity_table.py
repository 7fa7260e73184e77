"""The checkpoints' "controller form" table (issue 31): is each certificate's controller affine on its box?

    python bench/affinity_table.py checkpoints/*.json

One markdown row per file: its N, the form (``verifier.compiled.affinity``: affine, affine and clamped, nonlinear),
the largest deviation from the best affine fit [m/s^2] and as a share of the controller's range on the box
(the hull of the vehicles' boxes), the same before the clamp, and the affine fit's gains where affine.
"""

from __future__ import annotations

import sys
from pathlib import Path

from verifier.compiled.affinity import certificate_affinity
from verifier.model.certificate_io import load_certificate


def main(paths: list[str]) -> None:
    print("| file | N | controller | deviation from its best affine fit [m/s^2] (share of its range) | "
          "before the clamp [m/s^2] | affine law |")
    print("|---|---|---|---|---|---|")
    for path in paths:
        cert = load_certificate(path)
        a = certificate_affinity(cert)
        if a is None:
            continue
        law = "-" if a.kind == "nonlinear" else f"u = {a.fit[1]:.4g} e_p + {a.fit[2]:.4g} e_v"
        print(f"| `{Path(path).name}` | {cert.system.vehicles} | {a.kind} | {a.max_deviation:.3g} "
              f"({100 * a.share:.3g}%) | {a.raw_deviation:.3g} | {law} |")


if __name__ == "__main__":
    main(sys.argv[1:])
