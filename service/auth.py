"""API tokens: who is asking. A job is visible only to its owner.

Tokens come from TCSR_TOKENS ('user:token,...') or from the api_tokens table
(stored as SHA-256, created with `tcsr token USER`). They are sent as
`Authorization: Bearer TOKEN`, or as `?token=TOKEN` where a header cannot be
set (EventSource, a download link). Without auth (loopback embedded default)
every request is the user `local`.
"""

from __future__ import annotations

import hashlib
import hmac
import secrets

from anyio import to_thread
from fastapi import HTTPException, Request
from sqlalchemy import select
from starlette.types import ASGIApp, Receive, Scope, Send

from service.db import ApiToken, Database
from service.limits import send_json

LOCAL_USER = "local"
RESOLVED_USER = "tcsr_user"  # the request-state key where AuthFirst leaves the user


def hash_token(token: str) -> str:
    """SHA-256 hex of a token (what the database stores)."""
    return hashlib.sha256(token.encode()).hexdigest()


def create_token(db: Database, user: str) -> str:
    """A new random token for `user`, stored hashed; returns the token itself."""
    token = secrets.token_urlsafe(32)
    with db.session() as s:
        s.add(ApiToken(token_sha256=hash_token(token), user=user))
    return token


class Authenticator:
    """Maps a request to its user name, or answers 401."""

    def __init__(self, enabled: bool, tokens: dict[str, str], db: Database) -> None:
        self.enabled = enabled
        self.tokens = tokens
        self.db = db

    def user_for(self, token: str) -> str | None:
        """The user a token belongs to, or None."""
        for known, user in self.tokens.items():
            if hmac.compare_digest(known.encode(), token.encode()):
                return user
        with self.db.session() as s:
            row = s.scalar(select(ApiToken).where(ApiToken.token_sha256 == hash_token(token)))
            return row.user if row else None

    def resolve(self, authorization: str, query_token: str) -> tuple[str | None, str | None]:
        """(user, None) for valid credentials (an Authorization header's bearer
        token, else ?token=), else (None, why they are refused)."""
        scheme, _, token = authorization.partition(" ")
        if scheme.lower() != "bearer" or not token.strip():
            token = query_token
        token = token.strip()
        if not token:
            return None, "missing API token (Authorization: Bearer TOKEN)"
        user = self.user_for(token)
        return (user, None) if user is not None else (None, "unknown API token")

    def known_user(self, request: Request) -> str | None:
        """The request's user where no database lookup is needed (auth off, AuthFirst
        already resolved it, a token of TCSR_TOKENS); None otherwise."""
        if not self.enabled:
            return LOCAL_USER
        known = request.scope.get("state", {}).get(RESOLVED_USER)  # AuthFirst's lookup
        if known is not None:
            return known
        scheme, _, token = request.headers.get("authorization", "").partition(" ")
        token = token.strip() if scheme.lower() == "bearer" else ""
        for candidate, user in self.tokens.items():
            if token and hmac.compare_digest(candidate.encode(), token.encode()):
                return user
        return None

    def __call__(self, request: Request) -> str:
        known = self.known_user(request)
        if known is not None:
            return known
        user, reason = self.resolve(request.headers.get("authorization", ""),
                                    request.query_params.get("token", ""))
        if user is None:
            raise HTTPException(401, reason, headers={"WWW-Authenticate": "Bearer"})
        return user


class AuthFirst:
    """Refuse a request that sends a body without a valid token before reading
    a byte of the body (ASGI middleware): a client without a token cannot make
    the server spool or parse uploads. The user it found is left in the request's
    state for the routes' dependency (Authenticator), so the token is looked up once."""

    BODY_METHODS = frozenset({"POST", "PUT", "PATCH"})

    def __init__(self, app: ASGIApp, auth: Authenticator, prefix: str = "/api/") -> None:
        self.app = app
        self.auth = auth
        self.prefix = prefix

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if (scope["type"] != "http" or not self.auth.enabled
                or scope["method"] not in self.BODY_METHODS
                or not scope["path"].startswith(self.prefix)):
            await self.app(scope, receive, send)
            return
        headers = {k.lower(): v for k, v in scope.get("headers") or []}
        authorization = headers.get(b"authorization", b"").decode("latin-1")
        query = Request(scope).query_params.get("token", "")
        user, reason = await to_thread.run_sync(self.auth.resolve, authorization, query)
        if user is not None:
            scope.setdefault("state", {})[RESOLVED_USER] = user
            await self.app(scope, receive, send)
            return
        await send_json(send, 401, {"detail": reason}, headers=[
            (b"www-authenticate", b"Bearer"), (b"connection", b"close")])
