"""The bearer-token check every service puts on its mutating endpoints.

When the service's settings carry an ``api_token`` (from ``TELLDRIVE_API_TOKEN``), a request
must send ``Authorization: Bearer <token>``; tokens are compared in constant time
(``ServiceSettings.token_matches``). Each service keeps its settings on ``app.state.settings``.
"""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, HTTPException, Request, status
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

_bearer = HTTPBearer(auto_error=False, description="TELLDRIVE_API_TOKEN, when it is set")


async def require_token(
    request: Request,
    credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)],
) -> None:
    """401 unless the request carries the configured bearer token."""
    settings = request.app.state.settings
    if settings.api_token is None:
        return
    presented = credentials.credentials if credentials is not None else None
    if not settings.token_matches(presented):
        raise HTTPException(
            status.HTTP_401_UNAUTHORIZED,
            "missing or wrong bearer token",
            headers={"WWW-Authenticate": "Bearer"},
        )


#: ``dependencies=AUTH`` on a route or router makes it require the token.
AUTH = [Depends(require_token)]
