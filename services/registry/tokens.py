"""Per-bus tokens: random, shown once, stored as their sha256.

A token is 32 random bytes (``secrets.token_urlsafe``), so a plain sha256 is enough to store
it: a slow password hash only helps against guessing low-entropy secrets. Comparison is in
constant time.
"""

from __future__ import annotations

import hashlib
import hmac
import secrets


def new_token() -> str:
    return secrets.token_urlsafe(32)


def hash_token(token: str) -> str:
    return hashlib.sha256(token.encode("utf-8")).hexdigest()


def token_matches(token: str, token_sha256: str) -> bool:
    return hmac.compare_digest(hash_token(token), token_sha256)
