"""A classroom on one machine: N students, each with a bike, a 3D view and API calls.

It starts ``bikelab serve --mode per_student`` on loopback as its own process, then runs N
simulated students in this process. Each student:
- opens /lab/ (which gives it a bike and its cookie) and holds the 3D scene's WebSocket
  through the /lab relay, speaking viser's protocol, counting the bike's pose updates;
- every second or so reads /api/state, and now and then pushes its bike or moves a gain.

It reports, for the whole run: bikes, the real-time factor of the slowest bike, the
scenes' update rate (the server's display thread passes over every view that often, from
/api/health; and what each client saw: frames with a pose update of its bike, which a
bike lying still after a fall no longer sends), 5xx responses, the server's CPU and memory (start,
middle, end) and the real-time loop's statistics. Loopback only, bounded in time.

    .venv/bin/python benchmarks/bench_classroom.py --students 30 --seconds 600
"""

from __future__ import annotations

import argparse
import asyncio
import os
import random
import signal
import socket
import statistics
import subprocess
import sys
import time

import httpx
import msgspec
import psutil
import viser
import websockets
import zstandard
from viser import _messages

TOKEN = "classroom-benchmark-token"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Student:
    def __init__(self, base: str, index: int) -> None:
        self.base = base
        self.index = index
        self.http = httpx.AsyncClient(base_url=base, timeout=10)
        self.pose_updates = 0
        self.frames = 0
        self.errors_5xx = 0
        self.requests = 0
        self.session_id = ""
        self.scene_started = 0.0
        self._zstd = zstandard.ZstdDecompressor()

    async def open(self) -> None:
        r = await self.http.get("/lab/")
        r.raise_for_status()
        self.secret = self.http.cookies.get("bikelab_seat", "")  # the seat's capability

    async def scene(self, stop: asyncio.Event) -> None:
        url = self.base.replace("http", "ws") + "/lab"
        cookie = f"bikelab_seat={self.secret}"
        async with websockets.connect(url, subprotocols=[f"viser-v{viser.__version__}"],
                                      additional_headers={"Cookie": cookie},
                                      max_size=None) as ws:
            camera = _messages.ViewerCameraMessage(
                wxyz=(1.0, 0.0, 0.0, 0.0), position=(-0.5, 0.0, 0.1), fov=1.0, near=0.01,
                far=100.0, image_height=720, image_width=1280, look_at=(0.0, 0.0, 0.08),
                up_direction=(0.0, 0.0, 1.0))
            await ws.send(msgspec.msgpack.encode(camera.as_serializable_dict()))
            self.scene_started = time.monotonic()
            while not stop.is_set():
                try:
                    frame = await asyncio.wait_for(ws.recv(), timeout=1.0)
                except TimeoutError:
                    continue
                inner_len = int.from_bytes(frame[0:8], "little")
                comp_len = int.from_bytes(frame[8:16], "little")
                inner = self._zstd.decompress(frame[16:16 + comp_len], max_output_size=inner_len)
                batch = msgspec.msgpack.decode(inner)["messages"]
                self.frames += 1
                if any(m.get("type") == "SetOrientationMessage"
                       and str(m.get("name", "")).startswith("/bike")
                       for m in batch):
                    self.pose_updates += 1

    async def api(self, stop: asyncio.Event) -> None:
        rng = random.Random(self.index)
        while not stop.is_set():
            await asyncio.sleep(rng.uniform(0.5, 1.5))
            roll = rng.random()
            if roll < 0.15:
                r = await self.http.post("/api/push", json={"impulse_ns": rng.uniform(-0.04, 0.04)})
            elif roll < 0.25:
                r = await self.http.patch("/api/params", json={
                    "controller": {"kp_nm_rad": round(rng.uniform(2.5, 3.5), 2)}})
            else:
                r = await self.http.get("/api/state")
            self.requests += 1
            if r.status_code >= 500:
                self.errors_5xx += 1


async def run(args) -> dict:
    port = free_port()
    env = dict(os.environ, BIKELAB_TOKEN=TOKEN, BIKELAB_MODE="per_student",
               BIKELAB_MAX_SESSIONS=str(args.students + 5),
               # Every simulated student comes from 127.0.0.1: lift the per-address caps.
               BIKELAB_MAX_BIKES_PER_CLIENT=str(args.students + 5),
               BIKELAB_MAX_SOCKETS_PER_CLIENT=str(4 * args.students + 10))
    if args.sim_process is not None:
        env["BIKELAB_SIM_PROCESS"] = "1" if args.sim_process else "0"
    server = subprocess.Popen([sys.executable, "-m", "app.cli", "serve", "--port", str(port)],
                              env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    base = f"http://127.0.0.1:{port}"
    proc = psutil.Process(server.pid)
    try:
        async with httpx.AsyncClient(base_url=base, timeout=5) as c:
            for _ in range(300):
                try:
                    if (await c.get("/api/health")).status_code == 200:
                        break
                except httpx.HTTPError:
                    pass
                await asyncio.sleep(0.1)
            teacher = {"Authorization": f"Bearer {TOKEN}"}
            students = [Student(base, i) for i in range(args.students)]
            for s in students:
                await s.open()
            stop = asyncio.Event()
            tasks = [asyncio.create_task(s.scene(stop)) for s in students]
            tasks += [asyncio.create_task(s.api(stop)) for s in students]
            await asyncio.sleep(5.0)  # everyone connected and warm
            for s in students:
                s.pose_updates = 0
                s.session_id = (await s.http.get("/api/me")).json()["session_id"] or ""
            await c.post("/api/teacher/reset-all", headers=teacher, json={"lean_deg": 0})
            proc.cpu_percent()
            workers = proc.children()  # the bikes' own process, if they run in one
            for w in workers:
                w.cpu_percent()
            worker_cpu = []
            t0 = time.monotonic()
            first = {r["session_id"]: r["t_s"]
                     for r in (await c.get("/api/teacher/sessions", headers=teacher)).json()}
            rss = [proc.memory_info().rss]
            cpu = []
            scene_hz = []
            while time.monotonic() - t0 < args.seconds:
                await asyncio.sleep(min(10.0, args.seconds / 6))
                rss.append(proc.memory_info().rss)
                cpu.append(proc.cpu_percent())
                scene_hz.append((await c.get("/api/health")).json()["scene"]["achieved_hz"])
                worker_cpu.append(sum(w.cpu_percent() for w in workers))
            wall = time.monotonic() - t0
            rows = (await c.get("/api/teacher/sessions", headers=teacher)).json()
            last = {r["session_id"]: r["t_s"] for r in rows}
            fallen = sum(1 for r in rows if r["fallen"])
            health = (await c.get("/api/health")).json()
            stop.set()
            await asyncio.gather(*tasks, return_exceptions=True)
            for s in students:
                await s.http.aclose()
    finally:
        server.send_signal(signal.SIGINT)
        try:
            server.wait(15)
        except subprocess.TimeoutExpired:
            server.kill()
    rtf = {sid: (last[sid] - first[sid]) / wall for sid in first if sid in last}
    student_ids = {s.session_id for s in students}
    rates = [s.pose_updates / wall for s in students]
    return {
        "students": args.students,
        "bikes": len(last),
        "student_bikes": len(student_ids & set(rtf)),
        "wall_s": wall,
        "slowest_real_time_factor": min(rtf.values()),
        "median_real_time_factor": statistics.median(rtf.values()),
        "server_scene_updates_hz_min": min(scene_hz) if scene_hz else float("nan"),
        "server_scene_updates_hz_median": statistics.median(scene_hz) if scene_hz else float("nan"),
        "client_pose_updates_hz_min": min(rates),
        "client_pose_updates_hz_median": statistics.median(rates),
        "bikes_fallen_at_end": fallen,
        "requests": sum(s.requests for s in students),
        "errors_5xx": sum(s.errors_5xx for s in students),
        "cpu_percent_of_one_core_median": statistics.median(cpu) if cpu else float("nan"),
        "worker_cpu_percent_median": statistics.median(worker_cpu) if workers else 0.0,
        "rss_mb_start": rss[0] / 2**20,
        "rss_mb_mid": rss[len(rss) // 2] / 2**20,
        "rss_mb_end": rss[-1] / 2**20,
        "loop": health["loop"],
        "load_average": os.getloadavg(),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--students", type=int, default=30)
    ap.add_argument("--seconds", type=float, default=600.0)
    ap.add_argument("--sim-process", action=argparse.BooleanOptionalAction, default=None,
                    help="run the bikes in a process of their own (BIKELAB_SIM_PROCESS)")
    args = ap.parse_args()
    if not 1 <= args.students <= 60 or not 5 <= args.seconds <= 1800:
        sys.exit("students must be 1..60 and seconds 5..1800")
    r = asyncio.run(run(args))
    for k, v in r.items():
        print(f"{k:34s} {v:.3f}" if isinstance(v, float) else f"{k:34s} {v}")
    print("targets: slowest real-time factor >= 0.99, scene >= 20 Hz, no 5xx, memory flat")


if __name__ == "__main__":
    main()
