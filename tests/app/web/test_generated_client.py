"""The schema is usable by tools: a client generated from /openapi.json by
openapi-python-client (from PyPI) calls three routes of a real server, its answers and
refusals parsed into the generated models."""

from __future__ import annotations

import importlib
import json
import os
import subprocess
import sys
from pathlib import Path

import httpx
import pytest

TOKEN = "Zq8-tR4v_Lm2xW9pKc7Nd3Yh"
GENERATOR = Path(sys.executable).with_name("openapi-python-client")


@pytest.fixture(scope="module")
def server(server_factory):
    return server_factory(token=TOKEN, trust_loopback=False)


@pytest.fixture(scope="module")
def generated(server, tmp_path_factory):
    root = tmp_path_factory.mktemp("generated")
    doc = root / "openapi.json"
    doc.write_text(json.dumps(httpx.get(f"{server.url}/openapi.json").json()))
    env = {**os.environ, "PATH": f"{GENERATOR.parent}{os.pathsep}{os.environ.get('PATH', '')}"}
    done = subprocess.run([str(GENERATOR), "generate", "--path", str(doc), "--meta", "none",
                           "--output-path", str(root / "bikelab_api")],
                          capture_output=True, text=True, timeout=120, env=env, cwd=root)
    assert done.returncode == 0, done.stdout + done.stderr
    # The one thing it leaves out is its own limit: a text/plain request body (the robot's
    # gains file); every other operation is generated.
    said = done.stdout + done.stderr
    skipped = [line for line in said.splitlines() if "will not be generated" in line]
    assert skipped == ["WARNING parsing POST /api/robot/gains within robot. Endpoint will not be "
                       "generated."], said
    sys.path.insert(0, str(root))
    try:
        yield importlib.import_module("bikelab_api")
    finally:
        sys.path.remove(str(root))
        for name in [m for m in sys.modules if m == "bikelab_api" or m.startswith("bikelab_api.")]:
            del sys.modules[name]


def test_a_generated_client_calls_three_routes(server, generated):
    from bikelab_api.api.health import get_health
    from bikelab_api.api.parameters import patch_params
    from bikelab_api.api.teacher import list_sessions
    from bikelab_api.models import Health, Invalid, LabParams, LabParamsPatch, Problem

    client = generated.Client(base_url=server.url, raise_on_unexpected_status=True)
    teacher = generated.AuthenticatedClient(base_url=server.url, token=TOKEN,
                                            raise_on_unexpected_status=True)

    health = get_health.sync(client=client)
    assert isinstance(health, Health) and health.status == "ok" and health.sessions == 1

    patch = LabParamsPatch.from_dict({"controller": {"kp_nm_rad": 2.25}})
    done = patch_params.sync(client=teacher, body=patch)
    assert isinstance(done, LabParams) and done.controller.kp_nm_rad == 2.25
    refused = patch_params.sync(client=teacher, body=LabParamsPatch.from_dict(
        {"controller": {"kp_nm_rad": 99.0}}))
    assert isinstance(refused, Invalid)
    assert refused.detail[0].field == "controller.kp_nm_rad" and refused.detail[0].max_ == 10.0
    student = patch_params.sync_detailed(client=client, body=patch)
    assert student.status_code == 403 and isinstance(student.parsed, Problem)

    rows = list_sessions.sync(client=teacher)
    assert [r.session_id for r in rows] == ["main"]
    anon = list_sessions.sync_detailed(client=client)
    assert anon.status_code == 401 and "token" in anon.parsed.detail
