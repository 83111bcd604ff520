"""One JSON shape for every error the service answers.

    {"error": {"code": "invalid_input", "message": "model.n: 8 ...", "field": "model.n"}}

Extra keys ride along where they help the client (`expected_seq` on a 409 for a gap
in `seq`, `state` for a step sent to an ended mission).
"""

from __future__ import annotations

import logging
import re
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException

logger = logging.getLogger(__name__)

_FIELD_PREFIX = re.compile(r"^([A-Za-z_][\w.\[\]]*):\s")


class ApiError(Exception):
    """An error answer: HTTP status, a machine-readable code, a message, extras."""

    def __init__(self, status: int, code: str, message: str, field: str | None = None,
                 *, headers: dict[str, str] | None = None, **extra: Any) -> None:
        super().__init__(message)
        self.headers = headers
        self.status = status
        self.code = code
        self.message = message
        self.field = field
        self.extra = extra

    def body(self) -> dict[str, Any]:
        error: dict[str, Any] = {"code": self.code, "message": self.message, "field": self.field}
        error.update(self.extra)
        return {"error": error}


def invalid(message: str, field: str | None = None, **extra: Any) -> ApiError:
    return ApiError(422, "invalid_input", message, field, **extra)


def from_value_error(error: ValueError, section: str | None = None) -> ApiError:
    """Turn the planner's `ValueError("n: ...")` into a 422 naming `section.n`."""
    message = str(error) or "invalid value"
    match = _FIELD_PREFIX.match(message)
    field = match.group(1) if match else section
    if field is not None and section is not None and not field.startswith(section + "."):
        if field != section:
            field = f"{section}.{field}"
            message = f"{section}.{message}"
    return invalid(message, field)


def _loc_to_field(loc: tuple[Any, ...] | list[Any]) -> str | None:
    parts = [str(p) for p in loc]
    if parts and parts[0] in ("body", "query", "path", "header"):
        parts = parts[1:]
    field = ""
    for part in parts:
        if part.isdigit():
            field += f"[{part}]"
        else:
            field += f".{part}" if field else part
    return field or None


def validation_error(exc: RequestValidationError) -> ApiError:
    errors = exc.errors()
    if not errors:
        return invalid("invalid request")
    first = errors[0]
    if first.get("type") == "json_invalid":
        return invalid(f"body: malformed JSON ({first.get('msg', 'cannot parse')})", "body")
    field, message = _field_and_message(first)
    details = [dict(zip(("field", "message"), _field_and_message(e, bare=True), strict=True))
               for e in errors[:20]]
    return invalid(message, field, details=details)


def _field_and_message(error: Any, bare: bool = False) -> tuple[str | None, str]:
    """The field an error names and its message, `field: what` (or only `what`, `bare`).

    A schema validator's `ValueError` reads as the planner's do: pydantic's "Value error, "
    prefix dropped, and a message naming a field inside the one validated (`start.x` in
    `start`) names that field."""
    field = _loc_to_field(error.get("loc", ()))
    text = str(error.get("msg", "invalid value"))
    if error.get("type") == "value_error" and text.startswith("Value error, "):
        text = text.removeprefix("Value error, ")
        match = _FIELD_PREFIX.match(text)
        if match and field is not None and match.group(1).startswith(field + "."):
            field = match.group(1)
            return field, text[match.end():] if bare else text
    return field, text if bare else f"{field or 'body'}: {text}"


_STATUS_CODES = {400: "bad_request", 401: "unauthorized", 403: "forbidden", 404: "not_found",
                 405: "method_not_allowed", 409: "conflict", 413: "body_too_large",
                 415: "unsupported_media_type", 422: "invalid_input", 503: "not_ready"}


def install_error_handlers(app: FastAPI) -> None:
    async def api_error(_request: Request, exc: Exception) -> JSONResponse:
        assert isinstance(exc, ApiError)
        headers = dict(exc.headers or {})
        if exc.status == 401:
            headers["WWW-Authenticate"] = "Bearer"
        return JSONResponse(exc.body(), status_code=exc.status, headers=headers)

    async def request_validation(_request: Request, exc: Exception) -> JSONResponse:
        assert isinstance(exc, RequestValidationError)
        error = validation_error(exc)
        return JSONResponse(error.body(), status_code=error.status)

    async def http_error(_request: Request, exc: Exception) -> JSONResponse:
        assert isinstance(exc, StarletteHTTPException)
        if exc.status_code == 400:
            # FastAPI's "error parsing the body" (e.g. bytes that are not UTF-8): the
            # contract calls malformed input 422.
            error = invalid(f"body: malformed ({exc.detail})", "body")
            return JSONResponse(error.body(), status_code=422)
        code = _STATUS_CODES.get(exc.status_code, "error")
        # A body over the cap, found while reading a chunked one: the field is the body.
        field = "body" if exc.status_code == 413 else None
        error = ApiError(exc.status_code, code, str(exc.detail), field)
        return JSONResponse(error.body(), status_code=exc.status_code,
                            headers=getattr(exc, "headers", None))

    async def unexpected(request: Request, exc: Exception) -> JSONResponse:
        # A bug of ours, never the client's fault: say so without leaking internals.
        logger.exception("unexpected error on %s %s", request.method, request.url.path)
        error = ApiError(500, "internal_error", "internal error; the mission log is unchanged")
        return JSONResponse(error.body(), status_code=500)

    app.add_exception_handler(ApiError, api_error)
    app.add_exception_handler(RequestValidationError, request_validation)
    app.add_exception_handler(StarletteHTTPException, http_error)
    app.add_exception_handler(Exception, unexpected)


def from_pydantic(error: Any) -> ApiError:
    """A pydantic `ValidationError` (websocket frames) as the same 422 a route would give."""
    return validation_error(RequestValidationError(error.errors()))
