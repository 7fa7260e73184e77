"""The worked example of docs/own_system.md: an own system (a linearised inverted pendulum) from torch to a
certificate, verified, and the same networks through ONNX.  Run: ``python examples/pendulum.py OUT_DIR``.

x = (angle [rad], angular velocity [rad/s]), dt = 0.1 s: x+ = A x + B u, A = [[1, 0.1], [0.981, 1]] (unstable:
eigenvalues 1.31 and 0.69), B = [[0], [0.1]].  The controller is u = K x (poles 0.6 and 0.7) written as a
ReLU network with a raw output bias of 0.05 (as a torch model has one: pi(0) = 0.05), clamped to +-20;
V(x) = ||T x||_1 with T the closed loop's eigenbasis, a bias-free ReLU network.  Your own trained networks
take their place.
"""

from __future__ import annotations

import argparse
import json
import warnings
from pathlib import Path

import numpy as np
import torch
from torch import nn

from verifier import from_torch
from verifier.model.certificate_io import certificate_to_json
from verifier.verify import verify_certificate

A = np.array([[1.0, 0.1], [0.981, 1.0]])
B = np.array([[0.0], [0.1]])
BOX = ([-0.5, -0.5], [0.5, 0.5])


def networks() -> tuple[nn.Sequential, nn.Sequential]:
    """V (2-4-1, bias-free) and pi (2-2-1 with biases, Hardtanh(-20, 20)) as torch modules."""
    K = np.array([[-21.81, -7.0]])                      # A + B K has eigenvalues 0.7 and 0.6
    _, P = np.linalg.eig(A + B @ K)
    T = np.linalg.inv(P)
    T /= np.abs(T).max()
    V = nn.Sequential(nn.Linear(2, 4, bias=False), nn.ReLU(), nn.Linear(4, 1, bias=False))
    pi = nn.Sequential(nn.Linear(2, 2), nn.ReLU(), nn.Linear(2, 1), nn.Hardtanh(-20.0, 20.0))
    with torch.no_grad():
        V[0].weight.copy_(torch.tensor(np.vstack([T, -T])))
        V[2].weight.fill_(1.0)                           # V(x) = ||T x||_1
        pi[0].weight.copy_(torch.tensor(np.vstack([K, -K])))
        pi[0].bias.zero_()
        pi[2].weight.copy_(torch.tensor([[1.0, -1.0]]))  # relu(Kx) - relu(-Kx) = K x
        pi[2].bias.fill_(0.05)                           # the raw offset: pi(0) = 0.05
    return V, pi


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("out", type=Path, help="folder for cert_torch.json, V.onnx, pi.onnx and system.json")
    parser.add_argument("--eps2", type=float, default=0.01, help="the decrease margin claimed (0.35: violated)")
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    V, pi = networks()

    # 1. torch -> certificate (pi(0) = 0.05 is folded into the last bias: the certified pi is pi(x) - pi(0))
    cert = from_torch(V, pi, (A, B), BOX, eps1=0.01, eps2=args.eps2, fold_offset=True)
    (args.out / "cert_torch.json").write_text(certificate_to_json(cert))

    # 2. verify in-process (python -m verifier verify cert_torch.json does the same)
    report = verify_certificate(cert)
    print("from_torch:", "VERIFIED" if report.verified else "NOT VERIFIED",
          {name: r.status.value for name, r in report.conditions.items()})

    # 3. the same networks as ONNX, and the system file for python -m verifier from-onnx
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # torch's TorchScript exporter is deprecated, and needs no onnxscript
        for name, net in (("V", V), ("pi", pi)):
            torch.onnx.export(net, (torch.zeros(1, 2),), str(args.out / f"{name}.onnx"), dynamo=False)
    system = {"system": {"kind": "linear", "A": A.tolist(), "B": B.tolist()},
              "region": {"lower": BOX[0], "upper": BOX[1]}, "eps1": 0.01, "eps2": args.eps2}
    (args.out / "system.json").write_text(json.dumps(system, indent=1))
    return 0 if report.verified else 1


if __name__ == "__main__":
    raise SystemExit(main())
