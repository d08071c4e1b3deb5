"""Server settings: every one from a command-line flag or a ``BIKELAB_*`` environment
variable (flags win). They fail closed: the teacher's token is judged by its entropy
(a weak one is refused wherever the token is the only guard), and one is generated when
none is set.
"""

from __future__ import annotations

import ipaddress
import math
import re
import secrets
from collections import Counter
from typing import Literal

from pydantic import Field, SecretStr, field_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

MIN_TOKEN_BITS = 50.0
SIM_PROCESS_PER_STUDENT = True  # the default of ``sim_process`` for a per-student lab
# Words that cost a guesser nothing: removed before the entropy is estimated.
COMMON_WORDS = ("password", "passwort", "changeme", "change-me", "letmein", "welcome", "qwerty",
                "azerty", "admin", "secret", "bikelab", "teacher", "iloveyou", "default")
_HOST_NAME = re.compile(r"^[a-z0-9]([a-z0-9.-]{0,251}[a-z0-9])?$")


class SettingsError(ValueError):
    """The settings are unsafe or inconsistent; the server will not start."""


def token_bits(token: str) -> float:
    """A guesser's estimate of a token's entropy in bits (lower bound, not a promise).

    Common words and runs (``aaaa``, ``1234``, ``dcba``) are dropped first; what is left
    scores its length times its own per-character Shannon entropy, capped by the size of
    the character classes it uses.
    """
    rest = token.lower()
    for word in COMMON_WORDS:
        rest = rest.replace(word, "")
    kept: list[str] = []
    for ch in rest:  # a character one step (or zero) from the two before it adds nothing
        if len(kept) >= 2:
            d1 = ord(ch) - ord(kept[-1])
            d0 = ord(kept[-1]) - ord(kept[-2])
            if d1 == d0 and abs(d1) <= 1:
                continue
        kept.append(ch)
    n = len(kept)
    if n == 0:
        return 0.0
    counts = Counter(kept)
    shannon = sum(c / n * math.log2(n / c) for c in counts.values())
    classes = 0
    if any(c.islower() for c in token):
        classes += 26
    if any(c.isupper() for c in token):
        classes += 26
    if any(c.isdigit() for c in token):
        classes += 10
    if any(not c.isalnum() for c in token):
        classes += 32
    return min(n * shannon, n * math.log2(max(classes, 2)))


class Settings(BaseSettings):
    """How one Bike Lab server runs."""

    model_config = SettingsConfigDict(env_prefix="BIKELAB_", extra="ignore")

    host: str = Field("127.0.0.1", description="Address to listen on; 0.0.0.0 for a classroom.")
    port: int = Field(8000, ge=1, le=65535, description="HTTP port for the whole dashboard.")
    viser_port: int = Field(0, ge=0, le=65535,
                            description="Loopback port of the 3D scene's server (0: any free).")
    mode: Literal["shared", "per_student"] = Field(
        "shared", description="shared: one bike for everyone; per_student: a bike per browser.")
    max_sessions: int = Field(40, ge=1, le=500, description="Students' bikes at most (the "
                              "shared bike is not counted).")
    max_bikes_per_client: int = Field(
        4, ge=1, le=500, description="Bikes one client address may hold (raise it where every "
        "student appears as one address: a reverse proxy, rootless Podman).")
    max_sockets_per_client: int = Field(
        12, ge=1, le=1000, description="Open WebSockets (3D views and telemetry) per client address.")
    telemetry_hz_per_client: float = Field(
        60.0, ge=1.0, le=60000.0, description="Telemetry one client address may stream, in Hz "
        "summed over its sockets (60: one socket at the top rate, or two at 30).")
    idle_timeout_s: float = Field(1800.0, ge=10.0, le=86400.0,
                                  description="Forget a student's bike after this long unused.")
    sim_process: bool | None = Field(
        None, description="Step the bikes in a process of their own, so the real-time loop "
        "never waits for the web server (default: on for per_student, off for shared).")
    trust_loopback: bool = Field(True, description="In shared mode, treat requests from this "
                                 "machine's own loopback as the teacher's (off behind a proxy "
                                 "or port forwarding; the Docker image turns it off).")
    token: SecretStr | None = Field(None, description="The teacher's token: the teacher's "
                                    "controls, changes to a shared bike and the serial port.")
    allowed_hosts: str = Field("", description="Comma-separated host names (beside IP "
                               "addresses and localhost) the server answers to, e.g. a LAN name.")
    robot_hosts: str = Field("", description="Comma-separated hosts (names or IP addresses) "
                             "a socket:// robot may be on besides this machine's loopback.")
    teacher_session_s: float = Field(8 * 3600.0, ge=60.0, le=7 * 86400.0,
                                     description="A teacher's sign-in lasts this long.")

    @field_validator("host")
    @classmethod
    def _host_is_an_address(cls, v: str) -> str:
        if v != "localhost":
            try:
                ipaddress.ip_address(v)
            except ValueError:
                raise ValueError(f"host must be an IP address or localhost, got {v!r}") from None
        return v

    @field_validator("allowed_hosts")
    @classmethod
    def _names_are_host_names(cls, v: str) -> str:
        for name in (n.strip().lower() for n in v.split(",")):
            if name and not _HOST_NAME.match(name):
                raise ValueError(f"not a host name: {name!r}")
        return v

    @field_validator("robot_hosts")
    @classmethod
    def _robot_hosts_are_hosts(cls, v: str) -> str:
        for name in (n.strip().lower() for n in v.split(",")):
            if not name:
                continue
            try:
                ipaddress.ip_address(name.strip("[]"))
            except ValueError:
                if not _HOST_NAME.match(name):
                    raise ValueError(f"not a host name or IP address: {name!r}") from None
        return v

    @property
    def robot_host_names(self) -> frozenset[str]:
        return frozenset(n.strip().lower().strip("[]") for n in self.robot_hosts.split(",")
                         if n.strip())

    @property
    def token_value(self) -> str | None:
        return self.token.get_secret_value() if self.token is not None else None

    @property
    def extra_hosts(self) -> frozenset[str]:
        return frozenset(n.strip().lower() for n in self.allowed_hosts.split(",") if n.strip())

    @property
    def use_worker(self) -> bool:
        """Whether the bikes step in the worker process (`sim_process`, the setting's older name,
        kept so deployments that set BIKELAB_SIM_PROCESS keep working)."""
        if self.sim_process is not None:
            return self.sim_process
        return self.mode == "per_student" and SIM_PROCESS_PER_STUDENT

    @property
    def loopback(self) -> bool:
        return self.host == "localhost" or ipaddress.ip_address(self.host).is_loopback

    @property
    def loopback_is_teacher(self) -> bool:
        """Loopback callers count as the teacher only for the shared, single-user lab."""
        return self.trust_loopback and self.mode == "shared"

    @property
    def teacher_must_sign_in(self) -> bool:
        return not self.loopback_is_teacher

    def checked(self) -> tuple[Settings, bool]:
        """These settings with a token ensured, and whether it was generated here.

        Raises SettingsError for a weak token wherever the token is the only guard: a
        public bind, or loopback untrusted (behind a reverse proxy, in a container).
        """
        token = self.token.get_secret_value() if self.token is not None else None
        if token is None:
            generated = secrets.token_urlsafe(24)
            return self.model_copy(update={"token": SecretStr(generated)}), True
        guarded_by_token = not self.loopback or not self.trust_loopback or self.mode == "per_student"
        bits = token_bits(token)
        if guarded_by_token and bits < MIN_TOKEN_BITS:
            raise SettingsError(
                f"refusing a weak token (about {bits:.0f} bits, {MIN_TOKEN_BITS:.0f} needed): set "
                "BIKELAB_TOKEN to at least 20 random characters (e.g. from `python3 -c 'import "
                "secrets; print(secrets.token_urlsafe(24))'`), or leave it unset to have one "
                "generated")
        return self, False
