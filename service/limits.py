"""ASGI middleware that stops a request body at the upload limit (HTTP 413).

Checked twice: a Content-Length above the limit is refused before any byte is
read, and a body that grows past it (chunked uploads) is cut off as it streams (the
route's body parsing answers 413).
"""

from __future__ import annotations

import json

from starlette.exceptions import HTTPException
from starlette.types import ASGIApp, Message, Receive, Scope, Send


class BodyLimit:
    """Refuse request bodies above `max_bytes` with 413 and a JSON reason."""

    def __init__(self, app: ASGIApp, max_bytes: int) -> None:
        self.app = app
        self.max_bytes = max_bytes

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        headers = dict(scope.get("headers") or [])
        declared = headers.get(b"content-length")
        if declared is not None:
            try:
                too_big = int(declared) > self.max_bytes
            except ValueError:
                too_big = False
            if too_big:
                await self._refuse(send)
                return
        seen = 0

        async def limited_receive() -> Message:
            nonlocal seen
            message = await receive()
            if message["type"] == "http.request":
                seen += len(message.get("body", b""))
                if seen > self.max_bytes:
                    # raised inside the route's body parsing: FastAPI answers it
                    raise HTTPException(413, self._reason())
            return message

        await self.app(scope, limited_receive, send)

    def _reason(self) -> str:
        return f"request body larger than the limit of {self.max_bytes} bytes"

    async def _refuse(self, send: Send) -> None:
        await send_json(send, 413, {"detail": self._reason()},
                        headers=[(b"connection", b"close")])


async def send_json(send: Send, status: int, body: dict,
                    headers: list[tuple[bytes, bytes]] | None = None) -> None:
    """Answer an ASGI request with `body` as JSON (for middleware that answers
    before or instead of the app: BodyLimit, AuthFirst, LoopbackGuard, RequestIds)."""
    data = json.dumps(body).encode()
    await send({"type": "http.response.start", "status": status,
                "headers": [(b"content-type", b"application/json"),
                            (b"content-length", str(len(data)).encode()), *(headers or [])]})
    await send({"type": "http.response.body", "body": data})
