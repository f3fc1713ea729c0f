"""Without auth (the loopback default), only this machine's own pages may talk to us.

Auth is off only while the API listens on loopback, so any request is trusted
as the local user. A web page the user visits could still reach it: by DNS
rebinding (a name of the attacker's that resolves to 127.0.0.1, so the Host
header is that name) or by a cross-site form post (its Origin is the attacker's
site). With auth off, this ASGI middleware answers
- 400 to a Host header whose name is not in settings.loopback_hosts;
- 403 to a POST, PUT, PATCH or DELETE whose Origin header (when a browser sent
  one) names another host.
Both as JSON. Starlette's TrustedHostMiddleware checks the Host but answers
plain text and knows nothing of Origin, so this is our own.
"""

from __future__ import annotations

from urllib.parse import urlsplit

from starlette.types import ASGIApp, Receive, Scope, Send

from service.limits import send_json

UNSAFE_METHODS = frozenset({"POST", "PUT", "PATCH", "DELETE"})


def host_name(value: str) -> str:
    """'127.0.0.1:8000' -> '127.0.0.1', '[::1]:8000' -> '::1', lower case."""
    value = value.strip().lower()
    if value.startswith("["):
        return value[1:value.find("]")] if "]" in value else value
    return value.rsplit(":", 1)[0] if value.count(":") == 1 else value


class LoopbackGuard:
    """Host allow-list and Origin check for the auth-off mode (see the module)."""

    def __init__(self, app: ASGIApp, hosts: str) -> None:
        self.app = app
        self.hosts = {h.strip().lower() for h in hosts.split(",") if h.strip()}

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] not in ("http", "websocket"):
            await self.app(scope, receive, send)
            return
        headers = {k.lower(): v.decode("latin-1") for k, v in scope.get("headers") or []}
        host = host_name(headers.get(b"host", ""))
        if host not in self.hosts:
            await send_json(send, 400, {"detail": f"Host {host!r} is not this machine's "
                                                  f"(without auth only {sorted(self.hosts)} "
                                                  f"are served)"})
            return
        origin = headers.get(b"origin")
        if (scope.get("method") in UNSAFE_METHODS and origin and origin != "null"
                and host_name(urlsplit(origin).netloc) not in self.hosts):
            await send_json(send, 403, {"detail": f"cross-site request from {origin} refused: "
                                                  f"without auth only pages of this machine "
                                                  f"may change jobs"})
            return
        await self.app(scope, receive, send)

