"""One hostile client beside ten students: do the students notice?

It starts ``bikelab serve --mode per_student`` on loopback as its own process, then runs,
in this process, ten students, each from a loopback address of its own (127.0.0.11 ...),
as a classroom's laptops would be. Each student opens /lab/, holds its 3D view through the
relay (viser's protocol) and a telemetry socket at 30 Hz, and reads /api/state ten times
a second, timing each read.

Phases of ``--seconds`` each, quiet and hostile in turn (``--rounds`` pairs, then a last
quiet one), so that drift in the machine's load hits both. In a hostile phase one client
(127.0.0.99, in a process of its own, started and its interpreter up before the phase's
clock starts; every figure is of the phase's own seconds) meanwhile:
- keeps trying to hold 200 telemetry sockets at 60 Hz and 50 relay connections (the
  per-address cap closes all but a few at once, with 1013);
- sends bodies of 10 MB to /api/params and /api/preset, back to back (refused with 413
  from the Content-Length, unread), and chunked 2 MB bodies (refused at 1 MB).

It prints, per phase, the students' /api/state latency (median, p90), the real-time loop's
achieved rate (from /api/health), the students' bikes' real-time factor (simulated time
over wall time), the CPU the server and the bikes' worker used (percent of one core: the
hostile client's cost, which a loaded machine blurs less than latency), and what the
hostile client got; then each hostile phase against the mean of the quiet phases either
side of it (the machine's own drift cancels), the median of those changes against the
target (within 10%), and, beside it, the medians of the phases.

    .venv/bin/python benchmarks/bench_hostile.py --seconds 20 --rounds 2
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import os
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time

import httpx
import msgspec
import psutil
import viser
import websockets
from viser import _messages

TOKEN = "hostile-bench-Zq7xLp3mVt9K"
STUDENTS = 10
HOSTILE = "127.0.0.99"
ATTACKS = frozenset({"sockets", "relays", "bodies"})
CHILD_OVERLAP_S = 3.0  # the hostile client goes on this long after its phase has ended


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


async def ws_connect(port: int, local: str, path: str, cookie: str | None = None, **kw):
    """A WebSocket from the loopback address ``local`` (each client an address of its own)."""
    s = socket.socket()
    s.bind((local, 0))
    s.setblocking(False)
    try:
        await asyncio.get_running_loop().sock_connect(s, ("127.0.0.1", port))
    except OSError:
        s.close()
        raise
    headers = {"Cookie": cookie} if cookie else {}
    return await websockets.connect(f"ws://127.0.0.1:{port}{path}", sock=s, max_size=None,
                                    additional_headers=headers, open_timeout=10, **kw)


class Student:
    def __init__(self, port: int, index: int) -> None:
        self.port = port
        self.local = f"127.0.0.{11 + index}"
        self.http = httpx.AsyncClient(base_url=f"http://127.0.0.1:{port}", timeout=10,
                                      transport=httpx.AsyncHTTPTransport(local_address=self.local))
        self.latencies: list[float] = []
        self.errors = 0
        self.secret = ""

    async def open(self) -> None:
        r = await self.http.get("/lab/")
        r.raise_for_status()
        self.secret = self.http.cookies.get("bikelab_seat", "")

    async def scene(self, stop: asyncio.Event) -> None:
        ws = await ws_connect(self.port, self.local, "/lab", f"bikelab_seat={self.secret}",
                              subprotocols=[f"viser-v{viser.__version__}"])
        camera = _messages.ViewerCameraMessage(
            wxyz=(1.0, 0.0, 0.0, 0.0), position=(-0.5, 0.0, 0.1), fov=1.0, near=0.01,
            far=100.0, image_height=720, image_width=1280, look_at=(0.0, 0.0, 0.08),
            up_direction=(0.0, 0.0, 1.0))
        await ws.send(msgspec.msgpack.encode(camera.as_serializable_dict()))
        async with ws:
            while not stop.is_set():
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(ws.recv(), timeout=1.0)

    async def telemetry(self, stop: asyncio.Event) -> None:
        async with await ws_connect(self.port, self.local, "/api/telemetry?hz=30",
                                    f"bikelab_seat={self.secret}") as ws:
            while not stop.is_set():
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(ws.recv(), timeout=1.0)

    async def reads(self, stop: asyncio.Event) -> None:
        while not stop.is_set():
            t0 = time.perf_counter()
            try:
                r = await self.http.get("/api/state")
                if r.status_code != 200:
                    self.errors += 1
                else:
                    self.latencies.append(time.perf_counter() - t0)
            except httpx.HTTPError:
                self.errors += 1
            await asyncio.sleep(0.1)


class Hostile:
    def __init__(self, port: int) -> None:
        self.port = port
        self.counts = {"sockets_refused": 0, "sockets_held_max": 0, "bodies_sent": 0,
                       "bodies_413": 0, "relays_refused": 0}
        self._held = 0

    async def hold_socket(self, stop: asyncio.Event, path: str, **kw) -> None:
        while not stop.is_set():
            try:
                ws = await ws_connect(self.port, HOSTILE, path, **kw)
            except (OSError, websockets.WebSocketException, TimeoutError):
                await asyncio.sleep(0.05)
                continue
            held = False
            try:
                while not stop.is_set():
                    await asyncio.wait_for(ws.recv(), timeout=1.0)
                    if not held:  # accepted and streaming, not just accepted to be closed
                        held = True
                        self._held += 1
                        self.counts["sockets_held_max"] = max(self.counts["sockets_held_max"],
                                                              self._held)
            except TimeoutError:
                continue
            except websockets.ConnectionClosed as exc:
                key = "relays_refused" if path.startswith("/lab") else "sockets_refused"
                if exc.rcvd is not None and exc.rcvd.code in (1008, 1013):
                    self.counts[key] += 1
                await asyncio.sleep(0.05)
            finally:
                self._held -= held
                with contextlib.suppress(Exception):
                    await ws.close()

    async def bodies(self, stop: asyncio.Event) -> None:
        big = b"{" + b" " * (10 * 1024 * 1024) + b"}"
        transport = httpx.AsyncHTTPTransport(local_address=HOSTILE)
        async with httpx.AsyncClient(base_url=f"http://127.0.0.1:{self.port}", timeout=10,
                                     transport=transport) as c:
            i = 0
            while not stop.is_set():
                i += 1
                try:
                    if i % 2:
                        r = await c.patch("/api/params", content=big,
                                          headers={"content-type": "application/json"})
                    else:
                        async def chunks():
                            for _ in range(16):
                                yield b" " * (128 * 1024)

                        r = await c.post("/api/preset", content=chunks(),
                                         headers={"content-type": "application/json"})
                    self.counts["bodies_413"] += r.status_code == 413
                except httpx.HTTPError:
                    pass  # the server stopped reading: that is the point
                self.counts["bodies_sent"] += 1

    def tasks(self, stop: asyncio.Event, attacks: frozenset[str] = ATTACKS) -> list[asyncio.Task]:
        ts = []
        if "sockets" in attacks:
            ts += [asyncio.create_task(self.hold_socket(stop, "/api/telemetry?hz=60"))
                   for _ in range(200)]
        if "relays" in attacks:
            ts += [asyncio.create_task(self.hold_socket(
                stop, "/lab", subprotocols=[f"viser-v{viser.__version__}"])) for _ in range(50)]
        if "bodies" in attacks:
            ts.append(asyncio.create_task(self.bodies(stop)))
        return ts


async def hostile_child(port: int, seconds: float, attacks: frozenset[str] = ATTACKS) -> None:
    """The hostile client, in a process of its own (its own interpreter and event loop, as
    another machine would be): says "ready" once its interpreter is up, attacks for
    ``seconds`` (the phase, and a little more, so that it is attacking until the phase
    ends) and prints what it got as JSON."""
    print("ready", flush=True)
    hostile = Hostile(port)
    stop = asyncio.Event()
    tasks = hostile.tasks(stop, attacks)
    await asyncio.sleep(seconds + CHILD_OVERLAP_S)
    stop.set()
    await asyncio.gather(*tasks, return_exceptions=True)
    print(msgspec.json.encode(hostile.counts).decode(), flush=True)


async def get_json(admin: httpx.AsyncClient, path: str, **kw):
    """GET with one retry: a kept-alive connection the server closed meanwhile is no finding."""
    try:
        return (await admin.get(path, **kw)).json()
    except httpx.TransportError:
        return (await admin.get(path, **kw)).json()


async def sim_times(admin: httpx.AsyncClient) -> dict[str, float]:
    rows = await get_json(admin, "/api/teacher/sessions",
                          headers={"Authorization": f"Bearer {TOKEN}"})
    return {r["session_id"]: r["t_s"] for r in rows if r["session_id"] != "main"}


def cpu_s(server: psutil.Process) -> tuple[float, float]:
    """CPU seconds (user + system) so far: the web server's process, and the bikes' worker."""
    def used(p: psutil.Process) -> float:
        t = p.cpu_times()
        return t.user + t.system

    return used(server), sum(used(c) for c in server.children())


def cpu_of(proc: psutil.Process | None) -> float:
    """CPU seconds (user + system) a process has used so far (0 for none)."""
    if proc is None:
        return 0.0
    t = proc.cpu_times()
    return t.user + t.system


async def phase(name: str, seconds: float, students: list[Student], admin: httpx.AsyncClient,
                hostile: bool, server: psutil.Process, attacks: frozenset[str] = ATTACKS) -> dict:
    child = child_proc = None
    if hostile:  # started, and its interpreter up, before the phase's clock starts
        child = await asyncio.create_subprocess_exec(
            sys.executable, __file__, "--hostile-child", str(admin.base_url.port), str(seconds),
            "--attacks", ",".join(sorted(attacks)),
            stdout=asyncio.subprocess.PIPE)
        line = await asyncio.wait_for(child.stdout.readline(), timeout=60)
        if line.strip() != b"ready":
            raise SystemExit(f"the hostile client did not start: {line!r}")
        child_proc = psutil.Process(child.pid)
    for s in students:
        s.latencies.clear()
        s.errors = 0
    t_sim0 = await sim_times(admin)
    cpu0 = cpu_s(server)
    own0 = time.process_time()
    child0 = cpu_of(child_proc)
    t0 = time.monotonic()
    hz = []
    while time.monotonic() - t0 < seconds:
        await asyncio.sleep(min(2.0, seconds / 5))
        hz.append((await get_json(admin, "/api/health"))["loop"]["achieved_hz"])
    t_sim1 = await sim_times(admin)
    wall = time.monotonic() - t0
    cpu1 = cpu_s(server)
    own1 = time.process_time()
    child1 = cpu_of(child_proc)
    lat = sorted(x for s in students for x in s.latencies)  # the phase's reads only
    errors = sum(s.errors for s in students)
    counts = {}
    if child is not None:
        out, _ = await child.communicate()
        counts = msgspec.json.decode(out.strip().splitlines()[-1]) if out.strip() else {}
    rtf = [(t_sim1[k] - t_sim0[k]) / wall for k in t_sim0 if k in t_sim1]
    return {
        "phase": name,
        "state_latency_ms_median": 1000 * statistics.median(lat),
        "state_latency_ms_p90": 1000 * lat[int(0.9 * (len(lat) - 1))],
        "reads": len(lat),
        "read_errors": errors,
        "loop_hz_median": statistics.median(hz),
        "real_time_factor_min": min(rtf),
        "real_time_factor_median": statistics.median(rtf),
        "server_cpu_pct": 100 * (cpu1[0] - cpu0[0]) / wall,
        "worker_cpu_pct": 100 * (cpu1[1] - cpu0[1]) / wall,
        "students_cpu_pct": 100 * (own1 - own0) / wall,
        "hostile_cpu_pct": 100 * (child1 - child0) / wall,
        "hostile": counts,
    }


async def run(args) -> list[dict]:
    port = free_port()
    env = dict(os.environ, BIKELAB_TOKEN=TOKEN, BIKELAB_MODE="per_student")
    # The server's log goes to a file (a pipe nobody reads would stop the server once full);
    # what it logged is printed at the end: a traceback there is a finding.
    server = subprocess.Popen([sys.executable, "-m", "app.cli", "serve", "--port", str(port)],
                              env=env, stdout=subprocess.DEVNULL, stderr=args.server_log)
    proc = psutil.Process(server.pid)
    try:
        async with httpx.AsyncClient(base_url=f"http://127.0.0.1:{port}", timeout=10) as admin:
            for _ in range(300):
                try:
                    if (await admin.get("/api/health")).status_code == 200:
                        break
                except httpx.HTTPError:
                    pass
                await asyncio.sleep(0.1)
            students = [Student(port, i) for i in range(STUDENTS)]
            for s in students:
                await s.open()
            stop = asyncio.Event()
            background = [asyncio.create_task(fn(stop)) for s in students
                          for fn in (s.scene, s.telemetry, s.reads)]
            await asyncio.sleep(5.0)  # everyone connected and warm
            results = []
            for i in range(args.rounds):  # quiet and hostile alternate: drift hits both
                results.append(await phase(f"quiet {i + 1}", args.seconds, students, admin, False,
                                             proc))
                results.append(await phase(f"hostile {i + 1}", args.seconds, students, admin, True,
                                             proc, args.attacks))
            results.append(await phase(f"quiet {args.rounds + 1}", args.seconds, students, admin,
                                       False, proc))
            stop.set()
            await asyncio.gather(*background, return_exceptions=True)
            for s in students:
                await s.http.aclose()
            return results
    finally:
        server.send_signal(signal.SIGINT)
        try:
            server.wait(15)
        except subprocess.TimeoutExpired:
            server.kill()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=20.0, help="length of each phase")
    ap.add_argument("--rounds", type=int, default=2, help="quiet/hostile pairs (then one quiet)")
    ap.add_argument("--attacks", default=",".join(sorted(ATTACKS)),
                    help="what the hostile client does, comma-separated: "
                         "sockets (200 telemetry sockets at 60 Hz), relays (50 relay "
                         "connections), bodies (10 MB and chunked 2 MB bodies); default all")
    ap.add_argument("--hostile-child", nargs=2, metavar=("PORT", "SECONDS"),
                    help=argparse.SUPPRESS)
    args = ap.parse_args()
    args.attacks = frozenset(a.strip() for a in args.attacks.split(",") if a.strip())
    if not args.attacks or not args.attacks <= ATTACKS:
        ap.error(f"--attacks: choose from {', '.join(sorted(ATTACKS))}")
    if args.hostile_child:
        asyncio.run(hostile_child(int(args.hostile_child[0]), float(args.hostile_child[1]),
                                  args.attacks))
        return
    with tempfile.TemporaryFile("w+") as log:
        args.server_log = log
        results = asyncio.run(run(args))
        log.seek(0)
        logged = log.read()
    tracebacks = logged.count("Traceback (most recent call last)")
    print(f"server log: {len(logged.splitlines())} lines, {tracebacks} tracebacks")
    if logged.strip():
        print("  " + "\n  ".join(logged.strip().splitlines()[:20]))
    keys = ("state_latency_ms_median", "state_latency_ms_p90", "reads", "read_errors",
            "loop_hz_median",
            "real_time_factor_min", "real_time_factor_median", "server_cpu_pct", "worker_cpu_pct",
            "students_cpu_pct", "hostile_cpu_pct")
    print(f"{'':28s}" + "".join(f"{r['phase']:>14s}" for r in results))
    for k in keys:
        print(f"{k:28s}" + "".join(f"{r[k]:14.3f}" for r in results))
    quiet = [r for r in results if r["phase"].startswith("quiet")]
    hostile = [r for r in results if r["phase"].startswith("hostile")]
    for r in hostile:
        print(f"{r['phase']} client got: {r['hostile']}")
    # Each hostile phase against the mean of the quiet phases either side of it: the
    # machine's own drift (a shared host's) cancels, as it does not between the medians.
    for k in ("state_latency_ms_median", "loop_hz_median", "real_time_factor_median",
              "server_cpu_pct"):
        base = statistics.median(r[k] for r in quiet)
        hot = statistics.median(r[k] for r in hostile)
        pairs = [h[k] / ((q0[k] + q1[k]) / 2) - 1
                 for q0, h, q1 in zip(quiet, hostile, quiet[1:], strict=False)]
        change = statistics.median(pairs)
        print(f"{k}: hostile against the quiet phases either side, median of "
              f"{len(pairs)}: {100 * change:+.1f}% "
              f"({'within' if abs(change) <= 0.10 else 'OUTSIDE'} 10%; each "
              f"{', '.join(f'{100 * c:+.1f}%' for c in pairs)}); medians of the phases: "
              f"hostile {hot:.3f} vs quiet {base:.3f}, {100 * (hot / base - 1):+.1f}%")
    print(f"load average {os.getloadavg()}")


if __name__ == "__main__":
    main()
