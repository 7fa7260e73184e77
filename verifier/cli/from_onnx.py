"""``python -m verifier from-onnx``: a certificate from ONNX networks and a ``SYSTEM.json`` (issue 33).

Exit 0 with the certificate written to ``--out``; 2 for bad input (an unsupported operator, a shape that
does not fit the system, a bad system file, an origin that is not an equilibrium without
``--fold-offset``), one line on stderr; 4 when the ``onnx`` package is missing.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from pydantic import ValidationError

from verifier.cli.flags import EXIT_BAD_INPUT, named_error
from verifier.model.certificate import Network
from verifier.model.certificate_build import ConversionError
from verifier.model.certificate_io import CertificateError, certificate_to_json, errors_from_validation
from verifier.model.onnx_import import OnnxMissingError, from_onnx
from verifier.model.system_file import load_system

EXIT_ENVIRONMENT = 4
"""As ``verifier.cli.main``'s: the tool could not run (here: no onnx package)."""


def add_from_onnx_parser(sub: argparse._SubParsersAction) -> None:
    """The ``from-onnx`` subcommand's flags."""
    p = sub.add_parser("from-onnx", help="write a certificate from ONNX networks and a SYSTEM.json",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--controller", required=True, metavar="PI.onnx",
                   help="the controller: Gemm / MatMul + Add, Relu or LeakyRelu, and an optional last Clip")
    p.add_argument("--lyapunov", required=True, metavar="V.onnx", help="V: Gemm / MatMul + Add, Relu or LeakyRelu")
    p.add_argument("--system", required=True, metavar="SYSTEM.json",
                   help="the system, box and margins (docs/own_system.md: A, B or a platoon, region, eps1, eps2, "
                        "optional output_bounds)")
    p.add_argument("--out", required=True, metavar="CERT.json", help="where to write the certificate")
    p.add_argument("--fold-offset", action="store_true",
                   help="subtract pi(0) from the controller's last bias so that the origin is an equilibrium "
                        "(the certified controller is then pi(x) - pi(0)); off: such a controller is refused")


def from_onnx_command(args: argparse.Namespace) -> int:
    """Run ``from-onnx``; returns the exit code."""
    try:
        system = load_system(args.system)
    except CertificateError as exc:
        print(f"error: {named_error(args.system, exc)}", file=sys.stderr)
        return EXIT_BAD_INPUT
    try:
        cert = from_onnx(args.lyapunov, args.controller, system, fold_offset=args.fold_offset,
                         metadata={"source": {"lyapunov": str(args.lyapunov), "controller": str(args.controller),
                                              "system": str(args.system), "fold_offset": args.fold_offset}})
    except OnnxMissingError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_ENVIRONMENT
    except ConversionError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except ValidationError as exc:
        message = "; ".join(f"{f}: {m}" if f else m for f, m in errors_from_validation(exc))
        print(f"error: the networks do not fit {args.system}: {message}", file=sys.stderr)
        return EXIT_BAD_INPUT
    try:
        Path(args.out).write_text(certificate_to_json(cert) + "\n", encoding="utf-8")
    except OSError as exc:
        print(f"error: cannot write {args.out}: {exc.strerror or exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    print(f"wrote {args.out}: {cert.system.kind} system, n = {cert.state_dim}, V {_shape(cert.lyapunov)}, "
          f"pi {_shape(cert.controller)}; verify it: python -m verifier verify {args.out}")
    return 0


def _shape(net: Network) -> str:
    """Layer widths, ``2-16-1``."""
    return "-".join(str(n) for n in [net.in_features, *(lay.out_features for lay in net.layers)])
