"""``bikelab serve``: check the port, build the lab, print how to reach it, run uvicorn."""

from __future__ import annotations

import socket
import sys

import uvicorn

from app.core.params import LabParams
from app.web.lifecycle import Lab
from app.web.main import create_app
from app.web.relay import MAX_FRAME_BYTES
from app.web.settings import Settings


def port_free(host: str, port: int) -> str | None:
    """None if ``host:port`` can be listened on, else the reason."""
    try:
        with socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET) as s:
            s.bind((host, port))
    except OSError as exc:
        return exc.strerror or str(exc)
    return None


def start_message(settings: Settings, token_generated: bool) -> list[str]:
    """What the server prints: the URL, the mode, the teacher's page and its sign-in."""
    host, port = settings.host, settings.port
    shown = "127.0.0.1" if host in ("0.0.0.0", "::") else host
    lines = [f"Bike Lab is running. Open http://{shown}:{port}/ in a browser (Ctrl-C to stop)."]
    mode = ("one shared bike for everyone" if settings.mode == "shared"
            else "a bike for each student")
    lines.append(f"Mode: {settings.mode} ({mode}).")
    if not settings.loopback:
        lines.append(f"Students on the network open http://<this machine's address>:{port}/lab/")
    if settings.teacher_must_sign_in:
        lines.append(f"Teacher: http://{shown}:{port}/teacher (sign in with the token).")
    else:
        lines.append(f"Teacher: http://{shown}:{port}/teacher (no sign-in needed on this "
                     "machine; others sign in with the token).")
    if token_generated:
        token = settings.token_value or ""
        lines.append(f"Teacher's token (teacher's controls, serial port): {token}")
    return lines


def serve(settings: Settings, params: LabParams | None = None,
          token_generated: bool = False) -> int:
    """Run the lab until Ctrl-C; returns the exit status."""
    reason = port_free(settings.host, settings.port)
    if reason is not None:
        print(f"bikelab serve: cannot listen on {settings.host}:{settings.port}: {reason}",
              file=sys.stderr)
        return 2
    lab = Lab(params, settings=settings)
    config = uvicorn.Config(create_app(lab), host=settings.host, port=settings.port, workers=1,
                            log_level="warning", ws_max_size=MAX_FRAME_BYTES,
                            ws_per_message_deflate=False)
    for line in start_message(settings, token_generated):
        print(line, flush=True)
    uvicorn.Server(config).run()
    return 0
