"""Server settings: every one from a command-line flag or a ``BIKELAB_*`` environment
variable (flags win). They fail closed: on an address other than loopback the server
needs an operator token, and refuses a default or empty one.
"""

from __future__ import annotations

import ipaddress
import secrets
from typing import Literal

from pydantic import Field, SecretStr, field_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

WEAK_TOKENS = {"", "changeme", "change-me", "token", "secret", "password", "admin", "bikelab"}
MIN_TOKEN_LENGTH = 12
SIM_PROCESS_PER_STUDENT = True  # the default of ``sim_process`` for a per-student lab


class SettingsError(ValueError):
    """The settings are unsafe or inconsistent; the server will not start."""


class Settings(BaseSettings):
    """How one Bike Lab server runs."""

    model_config = SettingsConfigDict(env_prefix="BIKELAB_", extra="ignore")

    host: str = Field("127.0.0.1", description="Address to listen on; 0.0.0.0 for a classroom.")
    port: int = Field(8000, ge=1, le=65535, description="HTTP port for the whole dashboard.")
    viser_port: int = Field(0, ge=0, le=65535,
                            description="Loopback port of the 3D scene's server (0: any free).")
    mode: Literal["shared", "per_student"] = Field(
        "shared", description="shared: one bike for everyone; per_student: a bike per browser.")
    max_sessions: int = Field(40, ge=1, le=500, description="Refuse new bikes past this many.")
    idle_timeout_s: float = Field(1800.0, ge=10.0, le=86400.0,
                                  description="Forget a student's bike after this long unseen.")
    sim_process: bool | None = Field(
        None, description="Step the bikes in a process of their own, so the real-time loop "
        "never waits for the web server (default: on for per_student, off for shared).")
    trust_loopback: bool = Field(True, description="Treat requests from this machine's own "
                                 "loopback as the operator's (turn off behind a proxy).")
    token: SecretStr | None = Field(None, description="Operator token for the teacher's "
                                    "controls, session-wide changes and the serial port.")

    @field_validator("host")
    @classmethod
    def _host_is_an_address(cls, v: str) -> str:
        if v != "localhost":
            try:
                ipaddress.ip_address(v)
            except ValueError:
                raise ValueError(f"host must be an IP address or localhost, got {v!r}") from None
        return v

    @property
    def token_value(self) -> str | None:
        return self.token.get_secret_value() if self.token is not None else None

    @property
    def bikes_in_own_process(self) -> bool:
        if self.sim_process is not None:
            return self.sim_process
        return self.mode == "per_student" and SIM_PROCESS_PER_STUDENT

    @property
    def loopback(self) -> bool:
        return self.host == "localhost" or ipaddress.ip_address(self.host).is_loopback

    def checked(self) -> tuple[Settings, bool]:
        """These settings with a token ensured, and whether it was generated here.

        Raises SettingsError for a public bind with a weak token.
        """
        token = self.token.get_secret_value() if self.token is not None else None
        if token is None:
            generated = secrets.token_urlsafe(18)
            return self.model_copy(update={"token": SecretStr(generated)}), True
        if not self.loopback and (token.strip().lower() in WEAK_TOKENS
                                  or len(token) < MIN_TOKEN_LENGTH):
            raise SettingsError(
                f"refusing to listen on {self.host} with a default, empty or short token: set "
                f"BIKELAB_TOKEN to at least {MIN_TOKEN_LENGTH} random characters, or leave it "
                "unset to have one generated")
        return self, False
