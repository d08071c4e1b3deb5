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

Student 0 also moves its Kp slider every 0.5-1 s; the run prints the time from the move to
the next frame with its bike's pose (client side) and the server's own figure, from the
change arriving to the first pose queued after it was applied (``/api/health``).

Before the lab, the same students hold their 3D views on a bare viser server behind the
same relay (``bare_viser.py``: the same scene objects, the same pose updates, no physics,
no panel), and the lab's rates are printed as ratios of that baseline's.

    .venv/bin/python benchmarks/bench_classroom.py --students 30 --seconds 120
    .venv/bin/python benchmarks/bench_classroom.py --students 60 --seconds 120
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
KP_LABEL = "Lean gain Kp"
HERE = os.path.dirname(os.path.abspath(__file__))


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Student:
    def __init__(self, base: str, index: int, probe_slider: bool = False) -> None:
        self.base = base
        self.index = index
        self.secret = ""
        self.probe_slider = probe_slider  # this student times slider -> pose message
        self.kp_uuid = ""
        self.slider_sent: float | None = None
        self.slider_ms: list[float] = []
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
        headers = {"Cookie": f"bikelab_seat={self.secret}"} if self.secret else {}
        async with websockets.connect(url, subprotocols=[f"viser-v{viser.__version__}"],
                                      additional_headers=headers, max_size=None) as ws:
            if self.probe_slider:
                asyncio.get_running_loop().create_task(self.move_slider(ws, stop))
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
                    if self.slider_sent is not None:
                        self.slider_ms.append(1000 * (time.perf_counter() - self.slider_sent))
                        self.slider_sent = None
                if self.probe_slider and not self.kp_uuid:
                    for m in batch:
                        if (m.get("type") == "GuiSliderMessage" and str(
                                m.get("props", {}).get("label", "")).startswith(KP_LABEL)):
                            self.kp_uuid = m["uuid"]

    async def move_slider(self, ws, stop: asyncio.Event) -> None:
        """Move the Kp slider every 0.5-1 s, as a learner's browser sends it; the next
        frame with a pose of the bike closes the timing (client side, so it includes the
        relay and loopback: an upper bound on the server's GUI event -> pose message)."""
        rng = random.Random(1000 + self.index)
        while not stop.is_set():
            await asyncio.sleep(rng.uniform(0.5, 1.0))
            if not self.kp_uuid or self.slider_sent is not None:
                self.slider_sent = None
                continue
            msg = _messages.GuiUpdateMessage(self.kp_uuid,
                                             {"value": round(rng.uniform(2.5, 3.5), 2)})
            self.slider_sent = time.perf_counter()
            try:
                await ws.send(msgspec.msgpack.encode(msg.as_serializable_dict()))
            except websockets.ConnectionClosed:
                return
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


def process_cpu(procs: dict[str, psutil.Process]) -> dict[str, float]:
    """CPU of each process since the last call, % of one core (0 for one that is gone)."""
    out = {}
    for name, p in procs.items():
        try:
            out[name] = p.cpu_percent()
        except psutil.Error:
            out[name] = 0.0
    return out


def named_processes(server: psutil.Process) -> dict[str, psutil.Process]:
    """The server and its children (the bikes' worker, the display process), by role."""
    procs = {"server": server}
    for child in server.children():
        try:
            cmd = " ".join(child.cmdline())
        except psutil.Error:
            continue
        role = "display" if "display" in cmd else "worker" if "worker" in cmd else "child"
        procs[f"{role}_{child.pid}" if role in procs else role] = child
    return procs


async def wait_healthy(base: str, path: str, server: subprocess.Popen) -> None:
    async with httpx.AsyncClient(base_url=base, timeout=5) as c:
        for _ in range(600):
            if server.poll() is not None:
                raise SystemExit(f"server exited: {server.stderr.read().decode()[-2000:]}")
            try:
                if (await c.get(path)).status_code == 200:
                    return
            except httpx.HTTPError:
                pass
            await asyncio.sleep(0.1)
    raise SystemExit(f"server at {base} did not come up")


def stop_server(server: subprocess.Popen) -> None:
    server.send_signal(signal.SIGINT)
    try:
        server.wait(15)
    except subprocess.TimeoutExpired:
        server.kill()


async def run_baseline(args) -> dict:
    """The same students' 3D views on a bare viser server through the same relay."""
    port = free_port()
    server = subprocess.Popen([sys.executable, os.path.join(HERE, "bare_viser.py"),
                               "--port", str(port)],
                              stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    base = f"http://127.0.0.1:{port}"
    proc = psutil.Process(server.pid)
    try:
        await wait_healthy(base, "/health", server)
        students = [Student(base, i) for i in range(args.students)]
        stop = asyncio.Event()
        tasks = [asyncio.create_task(s.scene(stop)) for s in students]
        await asyncio.sleep(5.0)
        for s in students:
            s.pose_updates = 0
        procs = {"server": proc}
        process_cpu(procs)
        cpu, scene_hz = [], []
        t0 = time.monotonic()
        async with httpx.AsyncClient(base_url=base, timeout=5) as c:
            while time.monotonic() - t0 < args.baseline_seconds:
                await asyncio.sleep(min(10.0, args.baseline_seconds / 4))
                cpu.append(process_cpu(procs)["server"])
                scene_hz.append((await c.get("/health")).json()["scene"]["achieved_hz"])
        wall = time.monotonic() - t0
        stop.set()
        await asyncio.gather(*tasks, return_exceptions=True)
    finally:
        stop_server(server)
    rates = [s.pose_updates / wall for s in students]
    return {
        "wall_s": wall,
        "server_scene_updates_hz_min": min(scene_hz),
        "server_scene_updates_hz_median": statistics.median(scene_hz),
        "client_pose_updates_hz_min": min(rates),
        "client_pose_updates_hz_median": statistics.median(rates),
        "cpu_percent_of_one_core_median": statistics.median(cpu),
        "load_average": os.getloadavg(),
    }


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
        await wait_healthy(base, "/api/health", server)
        async with httpx.AsyncClient(base_url=base, timeout=5) as c:
            teacher = {"Authorization": f"Bearer {TOKEN}"}
            students = [Student(base, i, probe_slider=(i == 0)) for i in range(args.students)]
            for s in students:
                await s.open()
            stop = asyncio.Event()
            tasks = [asyncio.create_task(s.scene(stop)) for s in students]
            tasks += [asyncio.create_task(s.api(stop)) for s in students]
            await asyncio.sleep(5.0)  # everyone connected and warm
            for s in students:
                s.pose_updates = 0
                s.slider_ms.clear()
                s.session_id = (await s.http.get("/api/me")).json()["session_id"] or ""
            await c.post("/api/teacher/reset-all", headers=teacher, json={"lean_deg": 0})
            procs = named_processes(proc)
            procs["benchmark_clients"] = psutil.Process()  # the students, in this process
            process_cpu(procs)
            cpu: dict[str, list[float]] = {name: [] for name in procs}
            t0 = time.monotonic()
            first = {r["session_id"]: r["t_s"]
                     for r in (await c.get("/api/teacher/sessions", headers=teacher)).json()}
            rss = [sum(p.memory_info().rss for name, p in procs.items()
                       if name != "benchmark_clients")]  # the server and its children
            scene_hz = []
            while time.monotonic() - t0 < args.seconds:
                await asyncio.sleep(min(10.0, args.seconds / 6))
                rss.append(sum(p.memory_info().rss for name, p in procs.items()
                               if name != "benchmark_clients" and p.is_running()))
                for name, v in process_cpu(procs).items():
                    cpu[name].append(v)
                scene_hz.append((await c.get("/api/health")).json()["scene"]["achieved_hz"])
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
        stop_server(server)
    rtf = {sid: (last[sid] - first[sid]) / wall for sid in first if sid in last}
    student_ids = {s.session_id for s in students}
    rates = [s.pose_updates / wall for s in students]
    slider = sorted(students[0].slider_ms)
    out = {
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
        "slider_to_pose_ms_median": statistics.median(slider) if slider else float("nan"),
        "slider_to_pose_ms_p95": slider[int(0.95 * (len(slider) - 1))] if slider else float("nan"),
        "slider_changes_timed": len(slider),
        # The server's own: a control change arriving -> the first pose queued after it was
        # applied (every student's Kp changes, p95 of the last 200; /api/health).
        "server_control_to_pose_ms_p95": health["scene"].get("control_to_pose_ms_p95",
                                                             float("nan")),
        "bikes_fallen_at_end": fallen,
        "requests": sum(s.requests for s in students),
        "errors_5xx": sum(s.errors_5xx for s in students),
        "rss_mb_start": rss[0] / 2**20,
        "rss_mb_mid": rss[len(rss) // 2] / 2**20,
        "rss_mb_end": rss[-1] / 2**20,
        "loop": health["loop"],
        "scene": health["scene"],
        "load_average": os.getloadavg(),
    }
    for name, values in cpu.items():
        out[f"cpu_{name}_percent_median"] = statistics.median(values) if values else 0.0
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--students", type=int, default=30)
    ap.add_argument("--seconds", type=float, default=600.0)
    ap.add_argument("--baseline-seconds", type=float, default=None,
                    help="length of the bare-viser baseline run first (default: min(seconds, 60))")
    ap.add_argument("--no-baseline", action="store_true", help="skip the bare-viser baseline")
    ap.add_argument("--sim-process", action=argparse.BooleanOptionalAction, default=None,
                    help="run the bikes in a process of their own (BIKELAB_SIM_PROCESS)")
    args = ap.parse_args()
    if args.baseline_seconds is None:
        args.baseline_seconds = min(args.seconds, 60.0)
    if not 1 <= args.students <= 60 or not 5 <= args.seconds <= 1800 or not (
            5 <= args.baseline_seconds <= 1800):
        sys.exit("students must be 1..60 and seconds 5..1800")
    base = None if args.no_baseline else asyncio.run(run_baseline(args))
    r = asyncio.run(run(args))

    def show(d: dict, prefix: str = "") -> None:
        for k, v in d.items():
            k = prefix + k
            print(f"{k:40s} {v:.3f}" if isinstance(v, float) else f"{k:40s} {v}")

    show(r)
    if base is not None:
        show(base, "baseline_")
        for k in ("server_scene_updates_hz_min", "server_scene_updates_hz_median",
                  "client_pose_updates_hz_min", "client_pose_updates_hz_median"):
            ratio = r[k] / base[k] if base[k] else float("nan")
            print(f"{'ratio_' + k:40s} {ratio:.3f}")
    print("targets: slowest real-time factor >= 0.99, every client >= 20 Hz (60 students: 10),"
          " no 5xx, memory flat, lab/baseline >= 0.80, slider->pose p95 <= 20 ms (server side)")


if __name__ == "__main__":
    main()
