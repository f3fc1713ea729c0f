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

from fastapi import HTTPException, Request
from sqlalchemy import select

from service.db import ApiToken, Database

LOCAL_USER = "local"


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

    def __call__(self, request: Request) -> str:
        if not self.enabled:
            return LOCAL_USER
        header = request.headers.get("authorization", "")
        scheme, _, token = header.partition(" ")
        if scheme.lower() != "bearer" or not token.strip():
            token = request.query_params.get("token", "")
        token = token.strip()
        if not token:
            raise HTTPException(401, "missing API token (Authorization: Bearer TOKEN)",
                                headers={"WWW-Authenticate": "Bearer"})
        user = self.user_for(token)
        if user is None:
            raise HTTPException(401, "unknown API token", headers={"WWW-Authenticate": "Bearer"})
        return user
