"""A headless viser client: speaks viser's WebSocket protocol and records what it is sent.

It opens viser's WebSocket with the ``viser-v<version>`` subprotocol, sends a camera
message (a client counts as connected only after its first one), and decodes the
server's frames: 16 bytes of lengths, a zstd-compressed msgpack payload, then raw binary
buffers (not needed here). It can talk to viser's own port or to the dashboard's ``/lab``
relay, and it can send the messages a browser sends (e.g. a slider's ``GuiUpdateMessage``).

Used by the 3D-lab tests and by the dashboard benchmarks.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable

import msgspec
import viser
import zstandard
from viser import _messages
from websockets.sync.client import connect


class Probe:
    """A headless viser client: records every message the server sends it.

    ``where`` is viser's port on 127.0.0.1, or a full ``ws://`` URL (the ``/lab`` relay).
    Each message is kept with the monotonic time its frame arrived (``arrivals``).
    """

    def __init__(self, where: int | str) -> None:
        url = f"ws://127.0.0.1:{where}" if isinstance(where, int) else where
        self.ws = connect(url, max_size=None, subprotocols=[f"viser-v{viser.__version__}"])
        self.messages: list[dict] = []
        self.arrivals: list[float] = []
        self.frames = 0
        self.lock = threading.Lock()
        self._zstd = zstandard.ZstdDecompressor()
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()
        self.send(_messages.ViewerCameraMessage(
            wxyz=(1.0, 0.0, 0.0, 0.0), position=(-0.5, 0.0, 0.1), fov=1.0, near=0.01,
            far=100.0, image_height=720, image_width=1280, look_at=(0.0, 0.0, 0.08),
            up_direction=(0.0, 0.0, 1.0)))

    def send(self, message: _messages.Message) -> None:
        self.ws.send(msgspec.msgpack.encode(message.as_serializable_dict()))

    def set_value(self, uuid: str, value: object) -> None:
        """What a browser sends when the learner moves a control."""
        self.send(_messages.GuiUpdateMessage(uuid, {"value": value}))

    def _read(self) -> None:
        try:
            for frame in self.ws:
                now = time.monotonic()
                inner_len = int.from_bytes(frame[0:8], "little")
                comp_len = int.from_bytes(frame[8:16], "little")
                inner = self._zstd.decompress(frame[16:16 + comp_len],
                                              max_output_size=inner_len)
                batch = msgspec.msgpack.decode(inner)["messages"]
                with self.lock:
                    self.frames += 1
                    self.messages.extend(batch)
                    self.arrivals.extend([now] * len(batch))
        except Exception:
            pass

    def close(self) -> None:
        self.ws.close()

    def snapshot(self) -> list[dict]:
        with self.lock:
            return list(self.messages)

    def timed(self) -> list[tuple[float, dict]]:
        """Every message so far with the time its frame arrived."""
        with self.lock:
            return list(zip(self.arrivals, self.messages, strict=True))

    def wait_for(self, predicate: Callable[[list[dict]], object], timeout: float = 10.0):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            result = predicate(self.snapshot())
            if result:
                return result
            time.sleep(0.05)
        raise AssertionError("timed out waiting for the server")

    # ---- what the scene and panel look like to this client ------------------------------
    def node_names(self) -> set[str]:
        return {m["name"] for m in self.snapshot()
                if m["type"].endswith("Message") and "props" in m and "name" in m}

    def lean_deg(self, name: str = "/bike") -> float | None:
        """The node's roll as last sent, in the lab's sign (positive: top to the left)."""
        last = None
        for m in self.snapshot():
            if m["type"] == "SetOrientationMessage" and m["name"] == name:
                last = m["wxyz"]
        if last is None:
            return None
        w, x = last[0], last[1]
        return -math.degrees(2 * math.atan2(x, w))

    def gui(self, label_prefix: str, kind: str = "GuiSliderMessage") -> dict:
        for m in self.snapshot():
            if m["type"] == kind and str(m["props"].get("label", "")).startswith(label_prefix):
                return m
        raise KeyError(label_prefix)

    def gui_value(self, uuid: str) -> object:
        value = None
        for m in self.snapshot():
            if m.get("uuid") != uuid:
                continue
            if m["type"] == "GuiUpdateMessage" and "value" in m["updates"]:
                value = m["updates"]["value"]
            elif "value" in m and m["type"].startswith("Gui"):
                value = m["value"]
        return value

    def markdown_contents(self) -> list[str]:
        """Every markdown text as last sent (creations and later content updates)."""
        content: dict[str, str] = {}
        for m in self.snapshot():
            if m["type"] == "GuiMarkdownMessage":
                content[m["uuid"]] = m["props"]["_markdown"]
            elif m["type"] == "GuiUpdateMessage" and "_markdown" in m["updates"]:
                content[m["uuid"]] = m["updates"]["_markdown"]
        return list(content.values())

    def color_of(self, name: str) -> tuple | None:
        color = None
        for m in self.snapshot():
            if m.get("name") != name:
                continue
            if "props" in m and "color" in m["props"]:
                color = tuple(m["props"]["color"])
            elif m["type"] == "SceneNodeUpdateMessage" and "color" in m["updates"]:
                color = tuple(m["updates"]["color"])
        return color
