"""Settings shared by every service: a pydantic-settings base that each service subclasses.

Each service sets its own prefix (``TELLDRIVE_MEMORY_``, ``TELLDRIVE_TEACHER_``, ...). The API
token is shared by all services: ``TELLDRIVE_API_TOKEN``, or a per-service override such as
``TELLDRIVE_MEMORY_API_TOKEN``. Nothing is read at import time: build a settings object (or let
``create_app`` build one) when the environment is meant to be read; tests pass their own.
"""

from __future__ import annotations

import hmac
from typing import Any

from pydantic import AliasChoices, Field, SecretStr
from pydantic_settings import BaseSettings, SettingsConfigDict

#: The shared bearer token variable; ``<PREFIX>API_TOKEN`` overrides it for one service.
TOKEN_ENV = "TELLDRIVE_API_TOKEN"


def token_field(prefix: str) -> Any:
    """The ``api_token`` field for a service prefix: its own variable first, then the shared one."""
    return Field(
        default=None,
        validation_alias=AliasChoices(f"{prefix}API_TOKEN", TOKEN_ENV),
        description="bearer token required by mutating endpoints; unset: no authentication",
    )


def settings_config(prefix: str) -> SettingsConfigDict:
    """The settings model config of every service and library config: variables
    ``<prefix><FIELD>``, unknown variables ignored, frozen, fields also settable by name."""
    return SettingsConfigDict(env_prefix=prefix, extra="ignore", frozen=True, populate_by_name=True)


class ServiceSettings(BaseSettings):
    """Fields every service has. Subclasses set ``model_config = settings_config(PREFIX)`` and
    add their own."""

    model_config = settings_config("TELLDRIVE_")

    host: str = Field(default="127.0.0.1", description="bind address")
    port: int = Field(default=8000, ge=1, le=65535, description="TCP port")
    api_token: SecretStr | None = Field(
        default=None,
        validation_alias=AliasChoices(TOKEN_ENV),
        description="bearer token required by mutating endpoints; unset: no authentication",
    )
    max_body_bytes: int = Field(
        default=4 * 1024 * 1024, ge=1024, description="requests with larger bodies get 413 [bytes]"
    )

    def token_matches(self, presented: str | None) -> bool:
        """Constant-time comparison of a presented token with ours; True when none is set."""
        if self.api_token is None:
            return True
        if presented is None:
            return False
        expected = self.api_token.get_secret_value().encode()
        return hmac.compare_digest(presented.encode(), expected)
