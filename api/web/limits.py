"""Limits at the edge: ASGI middleware capping the request body size (413), whether or not
``Content-Length`` is sent, and uvicorn's HTTP protocol with a timeout on slow request heads."""

from __future__ import annotations

import asyncio
import json
from typing import Any

import h11
from starlette.types import ASGIApp, Message, Receive, Scope, Send
from uvicorn.protocols.http.h11_impl import H11Protocol

from api.web.errors import error_body


class BodyTooLargeError(Exception):
    """Raised from ``receive`` once a streamed body passes the cap."""


class BodySizeLimit:
    """Answer 413 to any request whose body exceeds ``max_bytes``: at once when ``Content-Length`` says
    so, otherwise as soon as the streamed bytes pass the cap (the handler stops reading)."""

    def __init__(self, app: ASGIApp, max_bytes: int):
        self.app, self.max_bytes = app, max_bytes

    async def _reply(self, send: Send, status: int, detail: str, field: str = "") -> None:
        body = json.dumps(error_body(detail, [(field, detail)] if field else [])).encode()
        await send({
            "type": "http.response.start",
            "status": status,
            "headers": [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode())],
        })
        await send({"type": "http.response.body", "body": body})

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        length = dict(scope["headers"]).get(b"content-length")
        if length is not None:
            try:
                declared = int(length)
            except ValueError:
                await self._reply(send, 400, "invalid Content-Length header", "content-length")
                return
            if declared > self.max_bytes:
                await self._reply(send, 413, f"the body has {declared} bytes; the limit is {self.max_bytes}")
                return
        received = 0
        started = False

        async def limited_receive() -> Message:
            nonlocal received
            message = await receive()
            if message["type"] == "http.request":
                received += len(message.get("body", b""))
                if received > self.max_bytes:
                    raise BodyTooLargeError
            return message

        async def tracking_send(message: Message) -> None:
            nonlocal started
            if message["type"] == "http.response.start":
                started = True
            await send(message)

        try:
            await self.app(scope, limited_receive, tracking_send)
        except BodyTooLargeError:
            if started:
                raise
            await self._reply(send, 413, f"the body exceeds the limit of {self.max_bytes} bytes")




class HeaderTimeoutProtocol(H11Protocol):
    """uvicorn's h11 protocol, closing a connection whose request head (request line and headers) is not
    complete ``header_timeout_s`` after its first byte (or after the connection opened), so slow-header
    clients cannot hold connections open (uvicorn itself only times out idle keep-alive connections).
    Requests h11 cannot parse are answered 400 in the service's JSON error shape.  Use
    ``header_timeout_protocol(seconds)`` for a class with the timeout set."""

    header_timeout_s = 10.0

    def __init__(self, *args: Any, **kwargs: Any):
        super().__init__(*args, **kwargs)
        self._head_timer: asyncio.TimerHandle | None = None
        self._head_cycle: object = None

    def _arm(self) -> None:
        self._head_cycle = self.cycle
        self._head_timer = self.loop.call_later(self.header_timeout_s, self._head_timed_out)

    def _disarm(self) -> None:
        if self._head_timer is not None:
            self._head_timer.cancel()
            self._head_timer = None

    def _head_timed_out(self) -> None:
        self._head_timer = None
        if not self.transport.is_closing():
            self.logger.warning("closing a connection: no complete request head in %g s", self.header_timeout_s)
            self.transport.close()

    def connection_made(self, transport: asyncio.Transport) -> None:  # type: ignore[override]
        super().connection_made(transport)
        self._arm()

    def data_received(self, data: bytes) -> None:
        between_requests = self.cycle is None or self.cycle.response_complete
        if self._head_timer is None and between_requests:
            self._arm()  # the first bytes of the next request on a keep-alive connection
        super().data_received(data)
        if self.cycle is not self._head_cycle:
            self._disarm()  # h11 parsed a whole request head: a new request cycle started

    def connection_lost(self, exc: Exception | None) -> None:
        self._disarm()
        super().connection_lost(exc)

    def send_400_response(self, msg: str) -> None:
        """A request h11 cannot parse (a malformed request line or header, e.g. a non-numeric
        ``Content-Length``) gets the service's JSON error shape, not uvicorn's plain text."""
        body = json.dumps(error_body("invalid HTTP request", [("", msg)])).encode()
        headers = [(b"content-type", b"application/json"), (b"connection", b"close")]
        for event in (h11.Response(status_code=400, headers=headers, reason=b"Bad Request"), h11.Data(data=body),
                      h11.EndOfMessage()):
            self.transport.write(self.conn.send(event))
        self.transport.close()


def header_timeout_protocol(timeout_s: float) -> type[HeaderTimeoutProtocol]:
    """``HeaderTimeoutProtocol`` with ``header_timeout_s = timeout_s`` (for ``uvicorn.Config(http=...)``)."""
    return type("HeaderTimeoutProtocol", (HeaderTimeoutProtocol,), {"header_timeout_s": timeout_s})
