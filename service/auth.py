"""Tokens: the operator's (every route) and one per mission (its drone's link and steps).

Tokens are compared in constant time (`hmac.compare_digest`) and never logged;
mission tokens are kept only as SHA-256 digests, in memory and in the log.
"""

from __future__ import annotations

import hashlib
import hmac
import logging
import re
import secrets
from dataclasses import dataclass
from typing import Literal

TOKEN_BYTES = 24


def new_token() -> str:
    return secrets.token_urlsafe(TOKEN_BYTES)


def token_digest(token: str) -> str:
    return hashlib.sha256(token.encode("utf-8", "surrogatepass")).hexdigest()


def tokens_equal(given: str, expected: str) -> bool:
    # Encode first: compare_digest on str refuses non-ASCII, which a client may send.
    return hmac.compare_digest(given.encode("utf-8", "surrogatepass"),
                               expected.encode("utf-8", "surrogatepass"))


def digest_matches(given: str, expected_digest: str) -> bool:
    return hmac.compare_digest(token_digest(given), expected_digest)


def bearer_token(authorization: str | None) -> str | None:
    """The token of an `Authorization: Bearer <token>` header, or None."""
    if not authorization:
        return None
    scheme, _, value = authorization.partition(" ")
    if scheme.lower() != "bearer" or not value.strip():
        return None
    return value.strip()


@dataclass(frozen=True)
class Principal:
    """Who is calling: the operator, or the drone of one mission."""

    kind: Literal["operator", "mission"]
    mission_id: str | None = None


# Query strings (`?token=...` on websockets and the page) and bearer headers, wherever
# a log line might carry them.
_TOKEN_PATTERNS = (
    re.compile(r"(token=)[^&\s\"']+", re.IGNORECASE),
    re.compile(r"(bearer\s+)[^\s\"']+", re.IGNORECASE),
)


def redact(text: str) -> str:
    for pattern in _TOKEN_PATTERNS:
        text = pattern.sub(r"\1[redacted]", text)
    return text


class RedactTokensFilter(logging.Filter):
    """A logging filter that blanks tokens out of a record before any handler sees it."""

    def filter(self, record: logging.LogRecord) -> bool:
        # Clean the arguments one by one rather than the formatted message: uvicorn's
        # access formatter reads `record.args` as a tuple.
        if isinstance(record.msg, str):
            record.msg = redact(record.msg)
        if isinstance(record.args, tuple):
            record.args = tuple(redact(a) if isinstance(a, str) else a for a in record.args)
        elif isinstance(record.args, dict):
            record.args = {k: redact(v) if isinstance(v, str) else v
                           for k, v in record.args.items()}
        return True


REDACTED_LOGGERS = ("", "uvicorn", "uvicorn.access", "uvicorn.error", "service", "fastapi")


def _add_filter(target: logging.Filterer) -> None:
    if not any(isinstance(f, RedactTokensFilter) for f in target.filters):
        target.addFilter(RedactTokensFilter())


def install_log_redaction() -> None:
    """Attach the filter to the loggers that see request lines and to their handlers, so
    that records from child loggers are cleaned too (idempotent)."""
    for name in REDACTED_LOGGERS:
        logger = logging.getLogger(name)
        _add_filter(logger)
        for handler in logger.handlers:
            _add_filter(handler)
