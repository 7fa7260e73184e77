"""Write a controller-only ``lyapcert/v1`` document from an unverified trainer checkpoint.

A ``--no-verify`` run at N = 100 writes its trained V (``||T x||_1`` with a 200 x 200 ``T``: about 4 MB
of JSON) next to the controller, but nothing about that V was ever checked, and only the controller is
used (``python -m platoon evaluate --controllers neural:FILE``).  This keeps the controller, the
region, eps and the metadata exactly, replaces V by a one-neuron placeholder (``leaky_relu(sum x)``,
which is no Lyapunov function), forces ``metadata.verified`` to false and records what was replaced in
``metadata.lyapunov_placeholder``.

    python bench/controller_document.py runs/paper100/checkpoint.json controllers/paper100.json
"""

from __future__ import annotations

import argparse
import hashlib
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from verifier.model.certificate import Network  # noqa: E402
from verifier.model.certificate_io import certificate_to_json, load_certificate  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("checkpoint", type=Path, help="the trainer's checkpoint.json")
    p.add_argument("out", type=Path, help="the document to write")
    args = p.parse_args(argv)
    raw = args.checkpoint.read_bytes()
    cert = load_certificate(args.checkpoint)
    n = cert.lyapunov.in_features
    placeholder = Network(activation=cert.lyapunov.activation,
                          layers=[{"weight": [[1.0] * n]}, {"weight": [[1.0]]}])
    meta = dict(cert.metadata or {})
    meta["verified"] = False
    meta["lyapunov_placeholder"] = (
        f"the trained V ({len(cert.lyapunov.layers[0].weight)} first-layer neurons) of {args.checkpoint.name} "
        f"(sha256 {hashlib.sha256(raw).hexdigest()[:16]}) is replaced by leaky_relu(sum x): "
        "this document is a controller, not a certificate (bench/controller_document.py)"
    )
    doc = cert.model_copy(update={"lyapunov": placeholder, "metadata": meta})
    args.out.write_text(certificate_to_json(doc) + "\n")
    print(f"wrote {args.out} ({args.out.stat().st_size} bytes)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
