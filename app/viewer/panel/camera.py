"""Camera views: behind, front, side and top, each framing the whole bike and its arrows,
and a follow mode that keeps the leaning (or fallen) bike in the middle.

The bike pivots on its contact line at the origin and is 15-20 cm tall with its labels;
a fall tips its top about 10 cm to either side. Each view's point of interest is set a
little toward the panel's side of the screen (the panel floats on the right), so the
bike sits in the part of the window the panel does not cover.
"""

from __future__ import annotations

import math

import viser

# name: (camera position, look-at point), metres, world axes (x forward, y left, z up).
VIEWS = {
    "Behind": ((-0.52, -0.16, 0.22), (0.0, -0.07, 0.09)),
    "Front": ((0.52, 0.16, 0.22), (0.0, 0.07, 0.09)),
    "Side": ((0.0, -0.6, 0.14), (0.07, 0.0, 0.09)),
    "Top": ((-0.18, -0.08, 0.62), (0.0, -0.07, 0.04)),
}
DEFAULT_VIEW = "Behind"
# On a phone held upright the panel covers the lower half: stand back, and aim below the
# bike so it sits in the upper half, whole.
PORTRAIT_DISTANCE = 2.1
PORTRAIT_DROP_M = 0.16
FOV_RAD = 0.75  # 43°
FOLLOW_HEIGHT_M = 0.09  # the point followed: this far up the frame from the contact line
FOLLOW_STEP_DEG = 0.5  # move the camera only when the lean changed by this much


def set_view(camera, name: str, portrait: bool = False) -> None:
    position, look_at = VIEWS[name]
    if portrait:
        px, py, pz = (a + PORTRAIT_DISTANCE * (p - a) for p, a in zip(position, look_at,
                                                                      strict=True))
        look_at = (look_at[0], look_at[1], look_at[2] - PORTRAIT_DROP_M)
        position = (px, py, pz - PORTRAIT_DROP_M)
    camera.position = position
    camera.look_at = look_at
    camera.fov = FOV_RAD
    camera.near = 0.005


class CameraControls:
    """The camera buttons of one client's panel, and the follow mode's updates."""

    def __init__(self, client: viser.ClientHandle) -> None:
        self.client = client
        self.following = False
        self.view = DEFAULT_VIEW
        self.portrait: bool | None = None  # known once the browser has said its size
        self._followed_lean: float | None = None
        self.buttons = client.gui.add_button_group(
            "Camera", (*VIEWS, "Follow"),
            hint="Look from behind, the front, the side or above; Follow keeps the bike in "
            "the middle as it leans or falls.")
        self.buttons.on_click(self._on_click)

    def _on_click(self, event) -> None:
        name = self.buttons.value
        if name == "Follow":
            self.following = True
            self._followed_lean = None
            return
        self.following = False
        self.view = name
        set_view(self.client.camera, name, bool(self.portrait))

    def _check_shape(self) -> None:
        """Re-aim the view when the window turns out to be a phone held upright."""
        try:
            aspect = float(self.client.camera.aspect)
        except Exception:  # the browser has not sent its camera yet
            return
        portrait = aspect < 0.9
        if portrait != self.portrait:
            self.portrait = portrait
            if not self.following:
                set_view(self.client.camera, self.view, portrait)

    def refresh(self, lean_deg: float) -> None:
        """In follow mode, aim at the frame as it leans (call at the panel's rate)."""
        self._check_shape()
        if not self.following or not math.isfinite(lean_deg):
            return
        if self._followed_lean is not None and abs(lean_deg - self._followed_lean) < FOLLOW_STEP_DEG:
            return
        self._followed_lean = lean_deg
        lean = math.radians(lean_deg)
        # Positive lean tips the top toward +y (the bike's left).
        y, z = FOLLOW_HEIGHT_M * math.sin(lean), FOLLOW_HEIGHT_M * math.cos(lean)
        cam = self.client.camera
        with self.client.atomic():
            cam.look_at = (0.0, y - 0.05, z)
            cam.position = (-0.5, y - 0.14, z + 0.13)
