"""Reading and writing ``lyapcert/v1`` documents, and the errors that name the field.

``parse_certificate`` (a decoded JSON document) and ``load_certificate`` (a file) validate strictly against
the models of ``verifier.model.certificate`` and raise ``CertificateError``, a list of ``(field path, message)``
pairs, never a traceback; ``format_location`` is the one formatter of a pydantic error location (the API's
errors use it too); ``certificate_to_json`` and ``json_schema`` write a certificate and the published schema.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from verifier.compiled.equilibrium import equilibrium_error
from verifier.model.certificate import FORMAT, Certificate


class CertificateError(ValueError):
    """A certificate document that cannot be used; ``errors`` lists ``(field path, message)`` pairs."""

    def __init__(self, errors: list[tuple[str, str]]):
        self.errors = errors
        super().__init__("; ".join(f"{loc}: {msg}" if loc else msg for loc, msg in errors))


TAGS = ("platoon", "linear", "network", "separable", "function-after", "vehicle_polytopes", "polytope")
"""pydantic location parts that name a union member or validator, not a field."""


def format_location(loc: tuple[Any, ...], skip: tuple[str, ...] = TAGS) -> str:
    """A pydantic error location as a field path: ``("lyapunov", "layers", 0, "weight")`` ->
    ``lyapunov.layers[0].weight`` (parts in ``skip`` left out).  The one location formatter."""
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        elif part in skip:
            continue
        else:
            out += ("." if out else "") + str(part)
    return out


def errors_from_validation(exc: ValidationError) -> list[tuple[str, str]]:
    """Turn a pydantic error into ``(field path, message)`` pairs that name the field."""
    out = []
    for err in exc.errors():
        msg = err["msg"].removeprefix("Value error, ")
        loc = format_location(err["loc"])
        # model-level validators already start their message with the sub-field they mean
        if ": " in msg and msg.split(": ", 1)[0].replace("[", "").replace("]", "").replace(".", "").replace(
            "-", ""
        ).replace("_", "").isalnum():
            head, rest = msg.split(": ", 1)
            loc, msg = (f"{loc}.{head}" if loc else head), rest
        out.append((loc, msg))
    return out


def parse_certificate(data: Any) -> Certificate:
    """Validate a decoded JSON document; raises ``CertificateError`` naming every bad field.  Types are
    strict: a number must be a JSON number (``"5"`` and ``true`` are errors, not 5.0 and 1.0).  A closed
    loop whose origin is not an equilibrium (``f(0) != 0``, ``verifier.compiled.equilibrium``) is refused too."""
    if not isinstance(data, dict):
        raise CertificateError([("", f"the document must be a JSON object, got {type(data).__name__}")])
    fmt = data.get("format", FORMAT)
    if fmt != FORMAT:
        raise CertificateError([("format", f"unsupported format {fmt!r}; this verifier reads {FORMAT!r}")])
    try:
        cert = Certificate.model_validate(data, strict=True)
    except ValidationError as exc:
        raise CertificateError(errors_from_validation(exc)) from None
    offset = equilibrium_error(cert)  # bad input, not a verdict: verifier.compiled.equilibrium
    if offset is not None:
        raise CertificateError([("controller", offset)])
    return cert


def read_json(path: str | Path) -> Any:
    """A JSON file decoded; raises ``CertificateError`` (one line, the file named) if it cannot be read or is
    not JSON.  ``NaN``/``Infinity`` literals decode to floats so that validation names the field holding
    them (``lyapunov.layers[1].weight[3][2]: Input should be a finite number``), as the service does."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise CertificateError([("", f"cannot read {path}: {exc.strerror or exc}")]) from None
    except UnicodeDecodeError:
        raise CertificateError([("", f"{path} is not UTF-8 text")]) from None
    try:
        return json.loads(text)
    except ValueError as exc:
        raise CertificateError([("", f"{path} is not valid JSON: {exc}")]) from None


def load_certificate(path: str | Path) -> Certificate:
    """Read and validate a certificate file; raises ``CertificateError`` (never a traceback) on bad input
    (``read_json``, then ``parse_certificate``)."""
    return parse_certificate(read_json(path))


def certificate_to_json(cert: Certificate, indent: int | None = 1) -> str:
    """Serialise a certificate (floats round-trip exactly)."""
    return cert.model_dump_json(indent=indent, exclude_none=False)


def json_schema() -> dict[str, Any]:
    """The published JSON Schema of ``lyapcert/v1``."""
    schema = Certificate.model_json_schema()
    # the parser takes ``lyapunov.kind: "network"`` spelt out (the default kind); so does the schema
    net = json.loads(json.dumps(schema["$defs"]["Network"]))
    net["properties"] = {"kind": {"const": "network", "type": "string", "title": "Kind",
                                  "description": "optional: the default kind, a network R^n -> R"},
                         **net["properties"]}
    net["title"] = "NetworkLyapunov"
    schema["$defs"]["NetworkLyapunov"] = net
    branches = schema["properties"]["lyapunov"]["oneOf"]
    schema["properties"]["lyapunov"]["oneOf"] = [
        {"$ref": "#/$defs/NetworkLyapunov"} if b == {"$ref": "#/$defs/Network"} else b for b in branches]
    schema["$id"] = "https://lyapcert.dev/schema/lyapcert-v1.json"
    schema["title"] = "lyapcert/v1 certificate"
    return schema
