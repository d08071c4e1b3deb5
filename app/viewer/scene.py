"""The bike in 3D: one client's viser scene, built from the bike parameters.

World axes: x points forward along the contact line, y to the bike's left, z up. Seen
from behind (the default camera), a positive lean tips the top to the LEFT, which is a
rotation of −θ about +x. The frame node pivots on the contact line at the origin; every
part of the robot hangs under it in frame coordinates, and the reaction wheel spins
under the frame by its angle relative to the frame.

Overlays: the push (an arrow at the axle, lingering a moment after the shove so it can
be seen), the motor's torque on the frame (an arc around the axle, labelled), the true "up" of the
frame beside the brain's estimate, and a status label. A fallen bike turns red.
"""

from __future__ import annotations

import functools
import math
import time

import numpy as np
import viser

from app.core.params import BikeParams
from app.runtime.session import SessionState
from app.runtime.status import Status
from app.viewer.viser_compat import set_orientation

ALUMINIUM = (196, 200, 206)
ALUMINIUM_DARK = (150, 156, 164)
FALLEN_RED = (220, 50, 47)
RUBBER = (40, 40, 44)
MOTOR_GREY = (90, 96, 104)
BATTERY = (52, 58, 64)
PCB_BLUE = (30, 90, 170)
PCB_PURPLE = (120, 60, 160)
L298_RED = (190, 40, 40)
HEATSINK = (30, 30, 30)
MARK = (250, 190, 40)
PUSH_COLOR = (225, 60, 30)
TORQUE_COLOR = (200, 40, 160)
TRUE_UP = (40, 150, 70)
EST_UP = (240, 150, 0)

WHEELBASE_M = 0.10  # road wheel centres, ±5 cm (the chassis plate is 120 mm long)
CHASSIS_LENGTH_M = 0.12
PUSH_LINGER_S = 0.6
UP_ARROW_M = 0.16
UP_ARROW_X_M = 0.095  # the up arrows stand just in front of the bike
DISC_X_M = -0.03  # the reaction-wheel disc sits at the rear, facing the camera
# Smallest change of a pose that is sent: far below a pixel, above float noise, so a
# balancing bike (always moving a little) is posed every pass and a bike lying still
# after a fall sends nothing.
LEAN_STEP_DEG = 0.001
WHEEL_STEP_RAD = 0.0005
# The torque arc shows in steps of 1/12 of the motor's largest torque. Every step's arc is
# built once, hidden; a change of torque shows another (two visibility messages of a few
# bytes), never resends the arc's points.
TORQUE_STEPS = 12


def quat_x(angle_rad: float) -> tuple[float, float, float, float]:
    """Rotation by ``angle_rad`` about +x as (w, x, y, z)."""
    return (math.cos(angle_rad / 2), math.sin(angle_rad / 2), 0.0, 0.0)


def lean_quat(lean_deg: float) -> tuple[float, float, float, float]:
    """The frame's orientation for a lean (positive: top to the left seen from behind)."""
    return quat_x(-math.radians(lean_deg))


QUAT_AXIS_X = (math.cos(math.pi / 4), 0.0, math.sin(math.pi / 4), 0.0)  # z axis onto x
QUAT_AXIS_Y = (math.cos(math.pi / 4), -math.sin(math.pi / 4), 0.0, 0.0)  # z axis onto y


@functools.lru_cache(maxsize=4 * TORQUE_STEPS + 8)
def torque_arc(radius: float, span_rad: float) -> tuple[np.ndarray, np.ndarray]:
    """The torque arc's segments and its arrow head for a span (cached: every client's
    scene builds the same ``2 * TORQUE_STEPS`` arcs)."""
    pts = _arc(radius, span_rad)
    segments = np.stack([pts[:-1], pts[1:]], axis=1)
    tail = pts[-1] + (pts[-1] - pts[-3]) * 0.2
    head = pts[-1] + (pts[-1] - pts[-3]) / np.linalg.norm(pts[-1] - pts[-3]) * 0.014
    segments.flags.writeable = False
    arrow = np.array([[tail, head]])
    arrow.flags.writeable = False
    return segments, arrow


def _arc(radius: float, span_rad: float, n: int = 24) -> np.ndarray:
    """Points of an arc in the y-z plane, starting at the top and turning by ``span_rad``."""
    a = np.linspace(0.0, span_rad, n)
    # Counter-clockwise seen from behind (from −x), starting at +z: toward +y (left).
    return np.stack([np.zeros(n), radius * np.sin(a), radius * np.cos(a)], axis=1)


class BikeScene:
    """One client's 3D bike, its ground and its overlays."""

    def __init__(self, scene: viser.SceneApi) -> None:
        self.scene = scene
        self.bike: BikeParams | None = None
        self._frame_parts: list = []
        self._push_until = 0.0
        self._push_force = 0.0
        self._last: dict[str, object] = {}
        scene.add_grid("/ground", width=1.0, height=1.0, plane="xy", cell_size=0.01,
                       section_size=0.1, cell_color=(215, 215, 215),
                       section_color=(160, 160, 160), fade_distance=3.0)

    # ---- geometry ---------------------------------------------------------------------
    def build(self, bike: BikeParams) -> None:
        """(Re)build the robot from its geometry; same names, so nodes are replaced."""
        s = self.scene
        self.bike = bike
        self._last.clear()
        road_r = bike.road_wheel_radius_m
        axle_h = bike.wheel_axle_height_m
        width = bike.chassis_width_m
        plate_z = road_r + 0.0015
        self.frame = s.add_frame("/bike", show_axes=False)
        parts = []
        parts.append(s.add_box("/bike/chassis", ALUMINIUM, (CHASSIS_LENGTH_M, width, 0.003),
                               position=(0.0, 0.0, plate_z)))
        for name, x in (("front", WHEELBASE_M / 2), ("rear", -WHEELBASE_M / 2)):
            s.add_cylinder(f"/bike/road_wheel_{name}", road_r, 0.008, RUBBER,
                           wxyz=QUAT_AXIS_Y, position=(x, 0.0, road_r))
            s.add_cylinder(f"/bike/road_hub_{name}", road_r * 0.45, 0.0085, ALUMINIUM_DARK,
                           wxyz=QUAT_AXIS_Y, position=(x, 0.0, road_r))
            parts.append(s.add_box(f"/bike/fork_{name}", ALUMINIUM, (0.008, 0.014, 0.006),
                                   position=(x, 0.0, road_r + 0.006)))
        # The bulkhead carrying the motor: from the plate up past the axle.
        mast_top = axle_h + 0.025
        mast_h = mast_top - plate_z
        parts.append(s.add_box("/bike/bulkhead", ALUMINIUM, (0.003, min(width, 0.05), mast_h),
                               position=(DISC_X_M + 0.012, 0.0, plate_z + mast_h / 2)))
        # The 37 mm gear motor in front of the bulkhead; its shaft is the wheel axle.
        motor_len = 0.06
        s.add_cylinder("/bike/motor", 0.0185, motor_len, MOTOR_GREY, wxyz=QUAT_AXIS_X,
                       position=(DISC_X_M + 0.014 + motor_len / 2, 0.0, axle_h))
        s.add_cylinder("/bike/shaft", 0.003, 0.016, ALUMINIUM_DARK, wxyz=QUAT_AXIS_X,
                       position=(DISC_X_M + 0.006, 0.0, axle_h))
        # Ballast (the battery), low down.
        bal_h = max(min(0.03, 2 * (bike.ballast_height_m - plate_z)), 0.012)
        s.add_box("/bike/ballast", BATTERY, (0.05, min(width * 0.8, 0.04), bal_h),
                  position=(0.028, 0.0, bike.ballast_height_m))
        # The L298 board with its heatsink, and the Arduino Micro, on the plate.
        s.add_box("/bike/l298", L298_RED, (0.03, min(width * 0.7, 0.04), 0.003),
                  position=(-0.042, 0.0, plate_z + 0.003))
        s.add_box("/bike/l298_heatsink", HEATSINK, (0.016, 0.02, 0.018),
                  position=(-0.042, 0.0, plate_z + 0.0135))
        # The GY-80 at its height, on a standoff in front of the motor.
        imu_x = 0.045
        post_h = max(bike.imu_height_m - plate_z, 0.002)
        parts.append(s.add_box("/bike/imu_post", ALUMINIUM, (0.004, 0.004, post_h),
                               position=(imu_x, 0.0, plate_z + post_h / 2)))
        s.add_box("/bike/imu", PCB_PURPLE, (0.025, 0.016, 0.0016),
                  position=(imu_x, 0.0, bike.imu_height_m))
        s.add_box("/bike/arduino", PCB_BLUE, (0.018, 0.012, 0.004),
                  position=(imu_x, 0.0, bike.imu_height_m + 0.003))
        # The reaction wheel: a disc spinning about the axle, with marks to see it turn.
        r, t = bike.wheel_radius_m, bike.wheel_thickness_m
        self.wheel = s.add_frame("/bike/reaction_wheel", show_axes=False,
                                 position=(DISC_X_M, 0.0, axle_h))
        s.add_cylinder("/bike/reaction_wheel/disc", r, t, ALUMINIUM, wxyz=QUAT_AXIS_X,
                       radial_segments=48)
        for k, (dy, dz) in enumerate(((0.0, 1.0), (1.0, 0.0))):
            s.add_box(f"/bike/reaction_wheel/spoke_{k}", ALUMINIUM_DARK,
                      (t + 0.001, 0.006 + 1.8 * r * dy, 0.006 + 1.8 * r * dz))
        s.add_box("/bike/reaction_wheel/mark", MARK, (t + 0.002, 0.012, 0.012),
                  position=(0.0, 0.0, 0.8 * r))
        self._frame_parts = parts
        self._build_overlays(bike)

    def _build_overlays(self, bike: BikeParams) -> None:
        s = self.scene
        self.push_arrow = s.add_arrows("/push", np.zeros((1, 2, 3)), PUSH_COLOR,
                                       shaft_radius=0.002, head_radius=0.005,
                                       head_length=0.012, visible=False)
        self.push_label = s.add_label("/push/label", "push", visible=False,
                                      anchor="bottom-center", font_screen_scale=0.8)
        self.torque_arc = s.add_frame(
            "/bike/torque_arc", show_axes=False,
            position=(DISC_X_M - 0.012, 0.0, bike.wheel_axle_height_m), visible=False)
        self.torque_levels: dict[tuple[int, int], viser.SceneNodeHandle] = {}
        radius = bike.wheel_radius_m + 0.012
        for sign, way in ((1, "ccw"), (-1, "cw")):
            for k in range(1, TORQUE_STEPS + 1):
                segments, arrow = torque_arc(radius, sign * k / TORQUE_STEPS * 1.5 * math.pi)
                name = f"/bike/torque_arc/{way}_{k:02d}"
                self.torque_levels[(sign, k)] = s.add_line_segments(
                    name, segments, TORQUE_COLOR, thickness=0.003, visible=False)
                s.add_arrows(f"{name}/head", arrow, TORQUE_COLOR, shaft_radius=0.0015,
                             head_radius=0.006, head_length=0.012)
        self.torque_label = s.add_label(
            "/bike/torque_arc/label", "motor torque on the frame",
            position=(0.0, 0.0, bike.wheel_radius_m + 0.03), anchor="bottom-center",
            font_screen_scale=0.7)
        for name, color, text, anchor in (("true_up", TRUE_UP, "true up", "bottom-center"),
                                          ("est_up", EST_UP, "estimate", "center-left")):
            node = s.add_frame(f"/{name}", show_axes=False, position=(UP_ARROW_X_M, 0.0, 0.0))
            s.add_arrows(f"/{name}/arrow", np.array([[[0, 0, 0], [0, 0, UP_ARROW_M]]]), color,
                         shaft_radius=0.0015, head_radius=0.005, head_length=0.012)
            tip = UP_ARROW_M + (0.006 if name == "true_up" else -0.012)
            s.add_label(f"/{name}/label", text, position=(0.0, 0.0, tip),
                        anchor=anchor, font_screen_scale=0.75)
            setattr(self, name, node)
        self.status = s.add_label("/status", "", position=(0.0, 0.0, 0.2),
                                  anchor="bottom-center")

    # ---- motion -----------------------------------------------------------------------
    def update(self, st: SessionState, bike: BikeParams, max_torque_nm: float,
               now: float | None = None, last_push: tuple[float, float] | None = None,
               force_pose: bool = False) -> None:
        """Pose everything from one snapshot (call inside the client's ``atomic()``).

        Only what changed is sent. ``last_push`` is (force N, monotonic time) of the latest
        push seen: a push lasts a few milliseconds, far less than a frame, so the snapshot
        alone would miss it. ``force_pose`` sends the frame's pose even if unchanged (the
        answer to a learner's change, so its effect is seen at once).
        """
        if bike != self.bike:
            self.build(bike)
        now = time.monotonic() if now is None else now
        if last_push is not None and now - last_push[1] < PUSH_LINGER_S and (
                last_push[1] + PUSH_LINGER_S > self._push_until):
            self._push_force = last_push[0]
            self._push_until = last_push[1] + PUSH_LINGER_S
        # Send a pose only when it moved: a bike lying still costs nothing.
        if force_pose:
            self._last.pop("lean", None)
        if self._moved("lean", st.lean_deg, LEAN_STEP_DEG):
            q = lean_quat(st.lean_deg)
            set_orientation(self.frame, q)
            set_orientation(self.true_up, q)
        if self._moved("wheel", st.wheel_angle_rad, WHEEL_STEP_RAD):
            set_orientation(self.wheel, quat_x(-st.wheel_angle_rad))
        if self._moved("est", st.lean_est_deg, LEAN_STEP_DEG):
            set_orientation(self.est_up, lean_quat(st.lean_est_deg))
        self._update_push(st, bike, now)
        self._update_torque(-st.motor_torque_nm, max_torque_nm)
        self._set_once("fallen", st.fallen, self._paint_frame)
        self._set_once("status", (st.condition, st.status), self._show_status)

    def _moved(self, key: str, value: float, threshold: float) -> bool:
        """True (and remembered) when ``value`` differs from the last one sent by more
        than ``threshold``."""
        last = self._last.get(key)
        if last is not None and abs(value - last) < threshold:
            return False
        self._last[key] = value
        return True

    def _set_once(self, key: str, value, apply) -> None:
        if self._last.get(key, object()) != value:
            self._last[key] = value
            apply(value)

    def _paint_frame(self, fallen: bool) -> None:
        for part in self._frame_parts:
            part.color = FALLEN_RED if fallen else ALUMINIUM

    def _show_status(self, shown: tuple[Status, str]) -> None:
        condition, words = shown
        self.status.text = words.upper() if condition is Status.FALLEN else words

    def _update_push(self, st: SessionState, bike: BikeParams, now: float) -> None:
        if st.push_force_n != 0.0:
            self._push_force = st.push_force_n
            self._push_until = now + PUSH_LINGER_S
        visible = now < self._push_until
        if visible:
            h = bike.wheel_axle_height_m
            lean = math.radians(st.lean_deg)
            tip = np.array([DISC_X_M - 0.03, h * math.sin(lean), h * math.cos(lean)])
            sign = 1.0 if self._push_force > 0 else -1.0
            length = min(0.03 + 0.004 * abs(self._push_force), 0.12)
            start = tip - np.array([0.0, sign * (length + 0.065), 0.0])
            end = tip - np.array([0.0, sign * 0.065, 0.0])
            self.push_arrow.points = np.array([[start, end]])
            self.push_label.position = tuple(0.5 * (start + end) + np.array([0, 0, 0.01]))
            side = "left" if sign > 0 else "right"
            self.push_label.text = f"push {side} {abs(self._push_force):.1f} N"
        self._set_once("push_visible", visible, self._show_push)

    def _show_push(self, visible: bool) -> None:
        self.push_arrow.visible = visible
        self.push_label.visible = visible

    def _update_torque(self, frame_torque_nm: float, max_torque_nm: float) -> None:
        frac = min(abs(frame_torque_nm) / max(max_torque_nm, 1e-9), 1.0)
        visible = frac > 0.02
        level = (1 if frame_torque_nm >= 0 else -1,
                 max(1, round(frac * TORQUE_STEPS))) if visible else None
        shown = self._last.get("torque_level")
        if level != shown:  # a steady torque sends nothing
            if shown is not None:
                self.torque_levels[shown].visible = False
            if level is not None:
                self.torque_levels[level].visible = True
            self._last["torque_level"] = level
        self._set_once("torque_visible", visible, self._show_torque)

    def _show_torque(self, visible: bool) -> None:
        self.torque_arc.visible = visible
