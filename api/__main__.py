"""``python -m api [--host H] [--port P] [--workers N] ...``: run the service under uvicorn.

Every setting of ``api.settings.Settings`` is a flag (``--max-time-limit-s 60``) and an environment
variable (``LYAPCERT_API_MAX_TIME_LIMIT_S=60``); flags win.  ``--port 0`` binds a free port;
``--port-file PATH`` writes the bound port there (for tests and scripts).
"""

from __future__ import annotations

import argparse
import logging
import os
import socket
import sys
import types
import typing
from pathlib import Path

import uvicorn
from pydantic import ValidationError

from api.app import create_app
from api.jobs.store import JobStore
from api.jobs.store_file import StoreError, lock_store
from api.settings import Settings, env_name
from api.web.limits import header_timeout_protocol

log = logging.getLogger("api")


def _flag_type(annotation: object) -> type:
    args = [a for a in typing.get_args(annotation) if a is not type(None)]
    base = args[0] if isinstance(annotation, types.UnionType) and args else annotation
    if typing.get_origin(base) is typing.Literal:
        return str
    return base if base in (int, float) else str  # type: ignore[return-value]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m api", description="The lyapcert verification service.")
    for name, info in Settings.model_fields.items():
        flag = "--" + name.replace("_", "-")
        help_text = f"{info.description or ''} [env {env_name(name)}; default {info.default}]"
        if info.annotation is bool:
            parser.add_argument(flag, action=argparse.BooleanOptionalAction, default=None, help=help_text)
        else:
            parser.add_argument(flag, type=_flag_type(info.annotation), default=None, help=help_text)
    parser.add_argument("--port-file", type=Path, help="write the bound port to this file")
    return parser


def _bind(host: str, port: int) -> socket.socket:
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    sock.bind((host, port))
    sock.set_inheritable(True)
    return sock


LOOPBACK_HOSTS = ("127.0.0.1", "::1", "localhost")


def auth_warning(settings: Settings, environ: typing.Mapping[str, str]) -> str | None:
    """The start-up warning when no token protects ``/verify`` and ``/jobs`` on a host reachable from
    other machines (any web page a visitor opens could then start solves), or None."""
    if settings.token is not None or settings.host in LOOPBACK_HOSTS or settings.host.startswith("127."):
        return None
    empty = env_name("token") in environ and not environ[env_name("token")].strip()
    why = f"{env_name('token')} is set but empty, so " if empty else ""
    return (f"{why}authentication is off while listening on {settings.host}: anyone who can reach this port "
            f"can start solves; set {env_name('token')} (or --token)")


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    overrides = {k: v for k, v in vars(args).items() if k != "port_file" and v is not None}
    try:
        settings = Settings.from_env(os.environ, **overrides)
    except ValidationError as exc:
        print(f"invalid settings:\n{exc}", file=sys.stderr)
        return 2
    logging.basicConfig(
        level=settings.log_level.upper(), format="%(asctime)s %(name)s %(levelname)s %(message)s"
    )
    try:  # before listening: a store that cannot work is a configuration error, not a crash later
        lock_store(settings.db_path)  # held until this process exits: one server per store
        store = JobStore(settings.db_path)
        try:
            store.check()
        finally:
            store.close()
    except StoreError as exc:
        print("error: " + " ".join(str(exc).split()), file=sys.stderr)  # one line, whatever SQLite said
        return 2
    warning = auth_warning(settings, os.environ)
    if warning is not None:
        log.warning("%s", warning)
    try:
        sock = _bind(settings.host, settings.port)
    except OSError as exc:
        print(f"error: cannot listen on {settings.host}:{settings.port}: {exc.strerror or exc}", file=sys.stderr)
        return 2
    port = sock.getsockname()[1]
    if args.port_file is not None:
        tmp = args.port_file.with_suffix(".tmp")
        tmp.write_text(str(port))
        tmp.replace(args.port_file)
    config = uvicorn.Config(
        create_app(settings),
        host=settings.host,
        port=port,
        log_level=settings.log_level,
        access_log=settings.access_log,
        limit_concurrency=settings.max_connections,
        timeout_keep_alive=settings.keep_alive_s,
        http=header_timeout_protocol(settings.header_timeout_s),
        timeout_graceful_shutdown=5,
        log_config=None,
    )
    log.info("listening on http://%s:%d", settings.host, port)
    uvicorn.Server(config).run(sockets=[sock])
    return 0


if __name__ == "__main__":
    sys.exit(main())
