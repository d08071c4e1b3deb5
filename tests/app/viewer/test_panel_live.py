"""The panel as a browser gets it from the full server, through the /lab relay."""

from __future__ import annotations

from viser_client import Probe


def test_panel_shows_the_loop_statistics_and_the_teachers_challenge(live_server):
    probe = Probe(live_server.url.replace("http", "ws") + "/lab")
    try:
        probe.wait_for(lambda _: any("p99 period error" in m for m in probe.markdown_contents()),
                       timeout=20)
        live_server.lab.registry.set_challenge("Survive a 0.06 N·s push")
        probe.wait_for(lambda _: any("Survive a 0.06" in m for m in probe.markdown_contents()),
                       timeout=10)
    finally:
        live_server.lab.registry.set_challenge("")
        probe.close()
