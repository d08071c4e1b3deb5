"""The lab's uses of viser's private surface (``app/viewer/viser_compat.py``) against the
viser installed: each takes its fast or only path and its effect reaches a client, so a
viser upgrade that moves any of them fails here rather than quietly taking the fallback.
(A direct connection to viser's port, refused by the path ``request_path`` reads, is held
in test_security.py.)"""

from __future__ import annotations

import pytest
import viser
from viser_client import Probe

from app.viewer import viser_compat
from app.viewer.scene import lean_quat


@pytest.fixture
def server():
    s = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    yield s
    s.stop()


def test_orientation_goes_through_viser_s_own_queue(server):
    node = server.scene.add_frame("/probe", show_axes=False)
    assert viser_compat.orientation_queue(node) is not None  # the fast path, not the fallback
    probe = Probe(server.get_port())
    try:
        probe.wait_for(lambda _: "/probe" in probe.node_names())
        viser_compat.set_orientation(node, lean_quat(3.0))
        assert node.wxyz == pytest.approx(lean_quat(3.0))
        probe.wait_for(lambda _: (lean := probe.lean_deg("/probe")) is not None
                       and abs(lean - 3.0) < 1e-6, timeout=20.0)
    finally:
        probe.close()


def test_a_slider_s_marks_are_replaced_and_reach_the_client(server):
    probe = Probe(server.get_port())
    try:
        probe.wait_for(lambda _: server.get_clients())
        slider = server.gui.add_slider("Probe slider", 0.0, 10.0, 0.1, 1.0, marks=((10.0, "10"),))
        uuid = probe.wait_for(lambda _: _shown(probe, "Probe slider"))["uuid"]
        assert viser_compat.set_slider_marks(slider, [(2.5, "here"), (10.0, "10")])

        def marks(_):
            for m in reversed(probe.snapshot()):
                if m.get("uuid") == uuid and m["type"] == "GuiUpdateMessage" \
                        and "_marks" in m["updates"]:
                    return [(k["value"], k["label"]) for k in m["updates"]["_marks"]]
            return None
        assert probe.wait_for(marks, timeout=20.0) == [(2.5, "here"), (10.0, "10")]
    finally:
        probe.close()


def _shown(probe: Probe, label: str) -> dict | None:
    try:
        return probe.gui(label)
    except KeyError:
        return None


def test_a_client_s_request_path_is_read_back_and_unknown_clients_read_as_none(server):
    probe = Probe(f"ws://127.0.0.1:{server.get_port()}/some/path")
    try:
        clients = probe.wait_for(lambda _: server.get_clients())
        (client_id,) = clients
        assert viser_compat.request_path(server, client_id) == "/some/path"
        assert viser_compat.request_path(server, client_id + 1000) is None
        viser_compat.close_client(server, client_id + 1000, 1008, "no such client")  # no error
    finally:
        probe.close()
