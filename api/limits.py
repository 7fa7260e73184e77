"""ASGI middleware capping the request body size (413), whether or not ``Content-Length`` is sent."""

from __future__ import annotations

import json

from starlette.types import ASGIApp, Message, Receive, Scope, Send

from api.errors import error_body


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


