"""Token authentication: a shared secret in the ``authorization`` metadata of every call.

The server checks the token in a gRPC interceptor, before any handler runs, so a refused call
never touches the memory. Tokens are compared in constant time (:func:`hmac.compare_digest`).
A token is read from ``--token-file`` / ``token_file=`` or from ``$ROBOLETHE_TOKEN``
(``$ROBOLETHE_TOKEN_FILE`` names a file); leading and trailing whitespace is ignored so that a
file written by ``echo`` works.
"""

from __future__ import annotations

import hmac
import os
import secrets
import stat
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import grpc

from robolethe.server.errors import ERROR_KEY, AuthenticationError

TOKEN_ENV = "ROBOLETHE_TOKEN"
TOKEN_FILE_ENV = "ROBOLETHE_TOKEN_FILE"
METADATA_KEY = "authorization"
_SCHEME = "Bearer "
MIN_TOKEN_CHARS = 16


def new_token() -> str:
    """A fresh random token (256 bits, URL-safe text)."""
    return secrets.token_urlsafe(32)


def load_token(token: str | None = None, token_file: str | Path | None = None) -> str | None:
    """The token to use: ``token``, else ``token_file``, else the environment.

    Args:
        token: the token itself.
        token_file: a file holding it.

    Returns:
        The token, or ``None`` if none is configured anywhere.

    Raises:
        AuthenticationError: the token file cannot be read or is empty.
    """
    if token is not None:
        return token.strip()
    if token_file is None and os.environ.get(TOKEN_ENV):
        return os.environ[TOKEN_ENV].strip()
    path = token_file if token_file is not None else os.environ.get(TOKEN_FILE_ENV)
    if not path:
        return None
    try:
        mode = os.stat(path).st_mode
        text = Path(path).read_text().strip()
    except OSError as err:
        raise AuthenticationError(f"cannot read token file {path}: {err}") from err
    if not text:
        raise AuthenticationError(f"token file {path} is empty")
    if mode & (stat.S_IRWXG | stat.S_IRWXO):
        warnings.warn(f"token file {path} is readable by other users; chmod 600 it",
                      stacklevel=2)
    return text


def check_server_token(token: str | None) -> str:
    """Validate the server's token.

    Raises:
        AuthenticationError: no token, or one too short to be a secret.
    """
    if not token:
        raise AuthenticationError(
            "a memory server needs a token: pass --token-file FILE or set "
            f"${TOKEN_ENV} (make one with: python -c 'import secrets; "
            "print(secrets.token_urlsafe(32))')")
    if len(token) < MIN_TOKEN_CHARS:
        raise AuthenticationError(f"the token is {len(token)} characters; use at least "
                                  f"{MIN_TOKEN_CHARS} random ones")
    return token


def call_metadata(token: str | None) -> tuple[tuple[str, str], ...]:
    """The metadata a client sends with every call."""
    return ((METADATA_KEY, _SCHEME + token),) if token else ()


class TokenInterceptor(grpc.ServerInterceptor):
    """Refuses every call whose ``authorization`` metadata is not ``Bearer <token>``.

    Args:
        token: the server's token.
    """

    def __init__(self, token: str) -> None:
        self._expected = (_SCHEME + token).encode()

    def _authorised(self, metadata: Any) -> bool:
        given = b""
        for key, value in metadata or ():
            if key == METADATA_KEY:
                given = value.encode() if isinstance(value, str) else bytes(value)
        return hmac.compare_digest(given, self._expected)

    def intercept_service(self, continuation: Callable[[Any], Any],
                          handler_call_details: Any) -> Any:
        """Pass authorised calls on; answer others with ``UNAUTHENTICATED``."""
        handler = continuation(handler_call_details)
        if handler is None or self._authorised(handler_call_details.invocation_metadata):
            return handler
        has_token = any(k == METADATA_KEY for k, _ in handler_call_details.invocation_metadata)
        message = ("wrong token" if has_token else "no token given") + (
            ": set $ROBOLETHE_TOKEN or pass token= / token_file= to connect()")

        def refuse(request: Any, context: grpc.ServicerContext) -> Any:
            context.set_trailing_metadata(((ERROR_KEY, "AuthenticationError"),))
            context.abort(grpc.StatusCode.UNAUTHENTICATED, message)

        # The refusal must have the same shape (unary or stream) as the method it replaces.
        if handler.response_streaming:
            def refuse_stream(request: Any, context: grpc.ServicerContext) -> Any:
                refuse(request, context)
                yield  # pragma: no cover - abort raises

            return grpc.unary_stream_rpc_method_handler(refuse_stream)
        return grpc.unary_unary_rpc_method_handler(refuse)
