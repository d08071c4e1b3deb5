"""The display side of the 3D lab: the scene governor's rules, the wake-up on a change,
one batch per view per pass, and the pose sent only when it changed."""

from __future__ import annotations

import time

import pytest
import viser
from conftest import wait_for
from viser_client import Probe

from app.runtime.loop import RealTimeLoop
from app.runtime.runner import InProcessRunner
from app.runtime.session import Session
from app.viewer import governor
from app.viewer.governor import CpuIdle, next_rate
from app.viewer.lab3d import Lab3D
from app.viewer.scene import torque_arc

pytestmark = pytest.mark.timeout(60)


# ---- the governor -----------------------------------------------------------------------
def test_bikes_in_their_own_process_keep_the_scenes_while_the_machine_has_cpu_to_spare():
    rate = 30.0
    for _ in range(10):  # the loop busy and even late, but half the machine idle
        rate = next_rate(rate, 30.0, new_overruns=5, busy_fraction=0.95, shared_lock=False,
                         cpu_idle=0.5)
    assert rate == 30.0


def test_bikes_in_their_own_process_slow_the_scenes_when_cpu_is_really_short():
    rate = next_rate(30.0, 30.0, new_overruns=3, busy_fraction=0.5, shared_lock=False,
                     cpu_idle=0.02)
    assert rate == pytest.approx(30.0 * governor.CUT)
    # Short of CPU but keeping time: the scenes are not the bikes' problem.
    assert next_rate(20.0, 30.0, new_overruns=0, busy_fraction=0.5, shared_lock=False,
                     cpu_idle=0.02) == pytest.approx(20.0 + governor.STEP_HZ)
    # A late tick or two in a second is jitter: not a reason to slow anyone.
    assert next_rate(20.0, 30.0, new_overruns=governor.JITTER_OVERRUNS, busy_fraction=0.5,
                     shared_lock=False, cpu_idle=0.0) == pytest.approx(20.0 + governor.STEP_HZ)
    for _ in range(30):
        rate = next_rate(rate, 30.0, new_overruns=5, busy_fraction=0.5, shared_lock=False,
                         cpu_idle=0.0)
    assert rate == governor.MIN_HZ
    # Late and short, or late with some idle below "spare": held, not raised.
    assert next_rate(10.0, 30.0, 5, 0.5, False, 0.15) == 10.0
    for _ in range(30):  # CPU to spare again: back to the full rate
        rate = next_rate(rate, 30.0, new_overruns=5, busy_fraction=0.5, shared_lock=False,
                         cpu_idle=0.4)
    assert rate == 30.0


def test_bikes_sharing_the_lock_slow_the_scenes_when_the_loop_is_busy():
    assert next_rate(30.0, 30.0, 0, 0.7, True, 0.9) == pytest.approx(30.0 * governor.CUT)
    assert next_rate(30.0, 30.0, 2, 0.3, True, 0.9) == pytest.approx(30.0 * governor.CUT)
    assert next_rate(30.0, 30.0, 2, 0.05, True, 0.0) == 30.0  # another program's doing
    assert next_rate(10.0, 30.0, 0, 0.1, True, 0.0) == pytest.approx(12.0)


def test_the_display_follows_the_governor_s_rate():
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        lab = Lab3D(server, lambda client: None, rate_hz=30.0)
        lab.govern(10, 0.5, shared_lock=False, cpu_idle=0.01)
        assert lab.rate_hz == pytest.approx(30.0 * governor.CUT)
        for _ in range(30):
            lab.govern(0, 0.5, shared_lock=False, cpu_idle=0.01)
        assert lab.rate_hz == pytest.approx(30.0)  # never above the rate it was built for
    finally:
        server.stop()


def test_cpu_idle_is_a_fraction_of_the_machine():
    idle = CpuIdle()
    t = time.perf_counter()
    while time.perf_counter() - t < 0.3:  # keep one core busy
        pass
    value = idle()
    assert value is not None and 0.0 <= value <= 1.0
    assert value < 0.9  # this process alone took a fair share of the machine


def test_cpu_idle_is_unknown_without_the_kernel_s_figures(tmp_path):
    assert CpuIdle(str(tmp_path / "missing"))() is None
    stat = tmp_path / "stat"
    stat.write_text("cpu  100 0 100 800 0 0 0 0 0 0\n")
    idle = CpuIdle(str(stat))
    stat.write_text("cpu  150 0 150 900 0 0 0 0 0 0\n")  # 100 idle of 200
    assert idle() == pytest.approx(0.5)


def test_the_torque_arc_is_cached_and_not_writable():
    a = torque_arc(0.06, 0.5)
    assert torque_arc(0.06, 0.5) is a
    with pytest.raises(ValueError):
        a[0][0, 0, 0] = 1.0


# ---- the display thread on a real viser server --------------------------------------------
class SlowRig:
    """One bike, its loop, viser and a Lab3D passing over the views at ``rate_hz``."""

    def __init__(self, rate_hz: float) -> None:
        self.session = Session(InProcessRunner(seed=1, lean_deg=1.0))
        self.server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
        self.loop = RealTimeLoop(lambda: [self.session])
        self.loop.start()
        self.lab = Lab3D(self.server, lambda client: self.session, rate_hz=rate_hz)
        self.lab.start()

    def stop(self) -> None:
        self.lab.stop()
        self.loop.stop()
        self.server.stop()


@pytest.fixture
def slow_rig():
    rig = SlowRig(rate_hz=0.01)  # a pass every 100 s: none comes while a test runs
    yield rig
    rig.stop()


def _poses(probe: Probe) -> int:
    """How many poses of the bike the client has been sent."""
    return sum(m["type"] == "SetOrientationMessage" and m["name"] == "/bike"
               for m in probe.snapshot())


def _connected(rig: SlowRig, probe: Probe) -> None:
    """The client's view built and the pose its scene was built with arrived."""
    wait_for(lambda: rig.lab.views, 20, "the client's view")
    probe.wait_for(lambda _: probe.lean_deg() is not None, timeout=20.0)


def test_a_change_to_the_bike_is_posed_at_once_between_slow_passes(slow_rig: SlowRig):
    probe = Probe(slow_rig.server.get_port())
    try:
        _connected(slow_rig, probe)
        passes = slow_rig.lab.passes
        for kp in (2.8, 3.1, 2.9):
            seen = _poses(probe)
            slow_rig.session.update_params({"controller": {"kp_nm_rad": kp}})
            probe.wait_for(lambda _, seen=seen: _poses(probe) > seen, timeout=20.0)
        # Each change was posed before the next pass: by the wake-up, not by a pass.
        assert slow_rig.lab.passes == passes
        assert len(slow_rig.lab._kick_ms) >= 3
        assert slow_rig.lab.display_stats()["change_to_pose_ms_p95"] > 0.0
    finally:
        probe.close()


def test_each_pass_sends_each_view_one_frame():
    slow_rig = SlowRig(rate_hz=10.0)
    probe = Probe(slow_rig.server.get_port())
    try:
        _connected(slow_rig, probe)
        start = slow_rig.lab.passes
        wait_for(lambda: slow_rig.lab.passes >= start + 2, 30, "the first plots sent")
        frames0, passes0 = probe.frames, slow_rig.lab.passes
        wait_for(lambda: slow_rig.lab.passes >= passes0 + 20, 40, "20 display passes")
        frames = probe.frames - frames0
        passes = slow_rig.lab.passes - passes0
        # The scene and the panel's turn share one frame: at most one frame a pass (and a
        # few for the bike's own changes between passes).
        assert frames <= passes + 5, (frames, passes)
    finally:
        probe.close()
        slow_rig.stop()


def test_a_change_of_torque_shows_another_prebuilt_arc_and_sends_no_points():
    from types import SimpleNamespace

    from app.core.params import LabParams
    from app.runtime.status import Status
    from app.viewer.scene import TORQUE_STEPS, BikeScene

    params = LabParams()
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        probe = Probe(server.get_port())
        try:
            time.sleep(0.5)  # connected: what the scene queues from now on reaches it
            scene = BikeScene(server.scene)
            max_torque = params.motor.max_torque_nm

            def pose(torque: float, lean: float = 0.5) -> None:
                st = SimpleNamespace(t_s=0.0, lean_deg=lean, lean_est_deg=lean,
                                     wheel_angle_rad=0.0, motor_torque_nm=torque,
                                     push_force_n=0.0, fallen=False,
                                     condition=Status.BALANCING, status="balancing")
                with server.atomic():
                    scene.update(st, params.bike, max_torque)

            pose(0.5 * max_torque)
            level = f"/bike/torque_arc/cw_{TORQUE_STEPS // 2:02d}"
            # The whole scene has arrived (it comes in several frames), the level shown.
            probe.wait_for(lambda ms: "/status" in probe.node_names() and any(
                m["type"] == "SetSceneNodeVisibilityMessage" and m["name"] == level
                and m["visible"] for m in ms), timeout=5.0)
            seen = len(probe.snapshot())
            pose(0.5 * max_torque)  # the same torque: nothing about the arc
            pose(-0.25 * max_torque)  # another: the old arc hidden, the new one shown
            probe.wait_for(lambda ms: any(
                m["type"] == "SetSceneNodeVisibilityMessage"
                and m["name"] == f"/bike/torque_arc/ccw_{TORQUE_STEPS // 4:02d}"
                and m["visible"] for m in ms[seen:]), timeout=20.0)
            arc = [m for m in probe.snapshot()[seen:] if "torque_arc" in m.get("name", "")]
            assert {m["type"] for m in arc} == {"SetSceneNodeVisibilityMessage"}, arc
            assert sorted((m["name"], m["visible"]) for m in arc) == [
                (f"/bike/torque_arc/ccw_{TORQUE_STEPS // 4:02d}", True),
                (f"/bike/torque_arc/cw_{TORQUE_STEPS // 2:02d}", False)]
        finally:
            probe.close()
    finally:
        server.stop()


def _kp_slider(probe: Probe) -> dict:
    """The Kp slider's message, once the panel has sent it."""
    return probe.wait_for(lambda _: next((m for m in probe.snapshot()
                                          if m["type"] == "GuiSliderMessage"
                                          and m["props"]["label"].startswith("Lean gain Kp")),
                                         None))


def test_a_slider_move_is_timed_to_the_pose_that_follows_it(slow_rig: SlowRig):
    from viser import _messages

    probe = Probe(slow_rig.server.get_port())
    try:
        kp = _kp_slider(probe)
        # The slider shows while the panel is still being built; the view (what a change
        # is posed in) is the lab's once the whole panel is.
        probe.wait_for(lambda _: slow_rig.lab.views)
        assert slow_rig.lab.scene_stats()["control_to_pose_ms_p95"] == 0.0
        passes = slow_rig.lab.passes
        timed = slow_rig.lab._gui_to_pose_ms
        for n, value in enumerate((2.7, 3.2), start=1):
            probe.send(_messages.GuiUpdateMessage(kp["uuid"], {"value": value}))
            probe.wait_for(lambda _, v=value: slow_rig.session.params.controller.kp_nm_rad == v)
            wait_for(lambda n=n: len(timed) >= n, 20, "the change's pose to be timed")
        # Timed from the change's arrival to the pose after it, and that pose came before
        # the next pass (the change wakes the display).
        assert slow_rig.lab.passes == passes
        assert len(timed) == 2 and slow_rig.lab.scene_stats()["control_to_pose_ms_p95"] > 0.0
    finally:
        probe.close()


def test_a_slider_move_is_posed_by_its_own_callback_without_the_display_thread(
        slow_rig: SlowRig):
    from viser import _messages

    slow_rig.lab._kick = lambda: None  # the display thread's wake-up does nothing now
    probe = Probe(slow_rig.server.get_port())
    try:
        kp = _kp_slider(probe)
        _connected(slow_rig, probe)
        passes = slow_rig.lab.passes
        for value in (2.7, 3.2):
            seen = _poses(probe)
            probe.send(_messages.GuiUpdateMessage(kp["uuid"], {"value": value}))
            probe.wait_for(lambda _, seen=seen: _poses(probe) > seen, timeout=20.0)
        # No pass came and the wake-up is gone: only the callback, posing the change it
        # applied, sent these poses.
        assert slow_rig.lab.passes == passes
        assert slow_rig.lab.scene_stats()["control_to_pose_ms_p95"] > 0.0
    finally:
        probe.close()
