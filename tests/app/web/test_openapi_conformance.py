"""The HTTP API keeps its OpenAPI promise: a valid 3.1 document, and a third-party
conformance run (schemathesis, every check, its four phases) over a real server finds
nothing. The robot's connect route is exercised too, and may open nothing but loopback.

The run's size and time are printed (``-s``); BENCHMARKS.md records them.
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
import time
from pathlib import Path
from urllib.parse import urlsplit

import httpx
import pytest
from openapi_spec_validator import validate

from app.robot.link import HostRefused, check_host
from app.web.settings import Settings

TOKEN = "Zq8-tR4v_Lm2xW9pKc7Nd3Yh"
ST = Path(sys.executable).with_name("st")
CONFIG = Path(__file__).with_name("schemathesis.toml")
SEED = 1
MAX_EXAMPLES = 20  # per operation and phase: the whole run takes a minute or two on 2 cores
LOOPBACK_HOSTS = {"127.0.0.1", "localhost", "[::1]"}


@pytest.fixture(scope="module")
def server(server_factory):
    # Loopback is not the teacher here: the protected routes need the token, as on a LAN.
    return server_factory(token=TOKEN, trust_loopback=False)


def test_the_document_is_valid_openapi_3_1(server):
    doc = httpx.get(f"{server.url}/openapi.json").json()
    assert doc["openapi"].startswith("3.1")
    validate(doc)  # the OpenAPI 3.1 meta-schema
    schemas = doc["components"]["schemas"]
    assert "HTTPValidationError" not in schemas and {"Invalid", "Problem", "FieldError"} <= set(schemas)
    for path, item in doc["paths"].items():
        for method, op in item.items():
            for code, answer in op["responses"].items():
                if code == "422":
                    assert answer["content"]["application/json"]["schema"] == {
                        "$ref": "#/components/schemas/Invalid"}, (method, path)
    csv = doc["paths"]["/api/telemetry.csv"]["get"]["responses"]["200"]["content"]
    assert list(csv) == ["text/csv"]
    assert doc["components"]["schemas"]["SessionState"]["properties"]["switches"]["prefixItems"]


def test_a_socket_robot_must_be_on_loopback_or_allowed(server):
    auth = {"Authorization": f"Bearer {TOKEN}"}
    for url in ("socket://10.0.0.7:5555", "socket://example.com:80", "socket://0:1",
                "socket://127.1:5"):
        r = httpx.post(f"{server.url}/api/robot/connect", json={"url": url}, headers=auth)
        assert r.status_code == 403, (url, r.text)
        d = r.json()["detail"][0]
        assert d["field"] == "url" and "BIKELAB_ROBOT_HOSTS" in d["msg"]
    assert server.lab.robot.status()["link"] == "disconnected"
    r = httpx.post(f"{server.url}/api/robot/connect", json={"url": "0"}, headers=auth)
    assert r.status_code == 422 and r.json()["detail"][0]["field"] == "url"
    # The allow-list: names and addresses, checked without looking anything up.
    allowed = Settings(robot_hosts="robot.lan, 10.0.0.7").robot_host_names
    assert check_host("socket://ROBOT.lan:5555", allowed) and check_host("socket://10.0.0.7:1", allowed)
    with pytest.raises(HostRefused):
        check_host("socket://10.0.0.8:1", allowed)
    with pytest.raises(ValueError, match="not a host name"):
        Settings(robot_hosts="robot lan")


@pytest.mark.timeout(1200)
def test_schemathesis_finds_nothing(server, tmp_path):
    har = tmp_path / "run.har"
    cmd = [str(ST), "--config-file", str(CONFIG), "run", f"{server.url}/openapi.json",
           "--checks", "all", "--phases", "examples,coverage,fuzzing,stateful",
           "--seed", str(SEED), "--max-examples", str(MAX_EXAMPLES), "--workers", "1",
           "--header", f"Authorization: Bearer {TOKEN}", "--no-color",
           "--report", "har", "--report-har-path", str(har), "--request-timeout", "30"]
    t0 = time.monotonic()
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=1100, cwd=tmp_path)
    elapsed = time.monotonic() - t0
    out = done.stdout + done.stderr
    generated = re.search(r"(\d+) generated", out)
    print(f"\nschemathesis: {generated.group(1) if generated else '?'} cases, "
          f"{elapsed:.0f} s (seed {SEED}, {MAX_EXAMPLES} examples)")
    assert done.returncode == 0, out[-6000:]
    assert generated and int(generated.group(1)) > 1000, out[-2000:]
    assert "Tested: " in out and "Server error" not in out

    # Every connect the server may have acted on named a device or a loopback host: any
    # other socket:// host was refused before anything was opened.
    tried = refused = 0
    for entry in json.loads(har.read_text())["log"]["entries"]:
        req = entry["request"]
        if urlsplit(req["url"]).path != "/api/robot/connect" or req["method"] != "POST":
            continue
        try:
            url = json.loads(req.get("postData", {}).get("text") or "null")["url"]
        except (TypeError, KeyError, ValueError):
            continue
        status = entry["response"]["status"]
        refused += isinstance(url, str) and url.startswith("socket://") and status == 403
        if isinstance(url, str) and url.startswith("socket://") and status not in (401, 403, 422):
            tried += 1
            host = url.removeprefix("socket://").rsplit(":", 1)[0].lower()
            assert host in LOOPBACK_HOSTS or host.startswith("127."), (url, status)
    assert server.lab.robot.status()["link"] in ("disconnected", "connected")
    print(f"socket:// connects refused: {refused}, tried on loopback: {tried}")
    assert refused >= 1  # the run did reach the host check
