"""Every failure answers JSON with a request id (ASGI middleware).

Each HTTP request gets an id, sent back as the `X-Request-ID` header and
logged with any failure. An exception that no route turned into an HTTP error
answers JSON instead of Starlette's plain-text 500, naming the request id:
- a full disk (ENOSPC, EDQUOT): 507, nothing of the request kept (uploads are
  spooled in scratch folders that are removed, jobs created all or nothing);
- MemoryError: 503, retry later or send less;
- anything else: 500, with the traceback in the log under the request id.
An exception raised after the response started (a stream) cannot change its
status: it is logged and re-raised.
"""

from __future__ import annotations

import errno
import logging
import uuid

from starlette.types import ASGIApp, Message, Receive, Scope, Send

from service.limits import send_json

log = logging.getLogger("tcsr.service")
FULL_DISK = {errno.ENOSPC, errno.EDQUOT}


def describe(exc: BaseException) -> tuple[int, str]:
    """(HTTP status, sentence) for an unexpected exception."""
    if isinstance(exc, OSError) and exc.errno in FULL_DISK:
        return 507, "the server's disk is full; nothing of this request was kept"
    if isinstance(exc, MemoryError):
        return 503, "the server ran out of memory for this request; retry later or send less"
    return 500, "internal error; it was logged"


class RequestIds:
    """Give each request an id (X-Request-ID) and answer unexpected errors as JSON."""

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        request_id = uuid.uuid4().hex[:16]
        scope.setdefault("state", {})["request_id"] = request_id
        started = False

        async def send_with_id(message: Message) -> None:
            nonlocal started
            if message["type"] == "http.response.start":
                started = True
                headers = [*message.get("headers", []), (b"x-request-id", request_id.encode())]
                message = {**message, "headers": headers}
            await send(message)

        try:
            await self.app(scope, receive, send_with_id)
        except Exception as exc:
            where = f"{scope.get('method')} {scope.get('path')}"
            log.error("request %s (%s) failed", request_id, where, exc_info=exc)
            if started:
                raise
            status, sentence = describe(exc)
            await send_json(send_with_id, status, {"detail": f"{sentence} (request {request_id})",
                                                   "request_id": request_id})
