"""Container smoke test of the crownsmith image (run by docker/smoke-test.sh).

Runs the image with podman, publishing gRPC and metrics on 127.0.0.1 only, and checks with a real
grpcio client (tests/python_client/client.py):

1. start → health SERVING, timed (limit: --max-start-s, default 3 s, from the container start);
2. the image's HEALTHCHECK (``crownsmith health`` inside the container) passes;
3. GenerateCrown on tests/data/sample_case returns a non-empty closed STL;
4. server RSS at idle and the peak under --clients concurrent requests (from /proc of the
   container's PID 1, i.e. the server itself);
5. SIGTERM (``podman stop``) while requests are in flight: every request completes, the container
   exits with status 0, within the grace period.

Prints one JSON object with the measured numbers; exits non-zero on the first failed check.
"""

from __future__ import annotations

import argparse
import datetime
import json
import pathlib
import re
import socket
import struct
import subprocess
import sys
import threading
import time
import urllib.request

import grpc
from grpc_health.v1 import health_pb2, health_pb2_grpc

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests" / "python_client"))
import client  # noqa: E402


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def podman(*args: str, check: bool = True, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run(["podman", *args], check=check, capture_output=True, text=True, timeout=timeout)


def stl_is_closed(data: bytes) -> bool:
    """Binary STL: every undirected edge (by exact vertex coordinates) used by exactly 2 facets."""
    if len(data) < 84:
        return False
    (n,) = struct.unpack_from("<I", data, 80)
    if n == 0 or len(data) != 84 + 50 * n:
        return False
    edges: dict[tuple, int] = {}
    for i in range(n):
        vals = struct.unpack_from("<12f", data, 84 + 50 * i)
        v = [vals[3:6], vals[6:9], vals[9:12]]
        for a, b in ((0, 1), (1, 2), (2, 0)):
            key = tuple(sorted((v[a], v[b])))
            edges[key] = edges.get(key, 0) + 1
    return all(c == 2 for c in edges.values())


def log_time(log: str, needle: str) -> datetime.datetime | None:
    """Timestamp of the first server log line containing ``needle`` (text log, ANSI stripped)."""
    for line in re.sub(r"\x1b\[[0-9;]*m", "", log).splitlines():
        if needle in line:
            stamp = line.split()[0]
            try:
                return datetime.datetime.fromisoformat(stamp.replace("Z", "+00:00"))
            except ValueError:
                continue
    return None


def rss_kib(pid: int, field: str) -> int:
    """VmRSS / VmHWM of a process, KiB."""
    for line in pathlib.Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith(field + ":"):
            return int(line.split()[1])
    raise RuntimeError(f"no {field} in /proc/{pid}/status")


def in_flight(metrics_port: int) -> float:
    text = urllib.request.urlopen(f"http://127.0.0.1:{metrics_port}/metrics", timeout=2).read().decode()
    for line in text.splitlines():
        if line.startswith("crownsmith_in_flight "):
            return float(line.split()[1])
    return 0.0


class Fail(Exception):
    pass


def check(cond: bool, what: str) -> None:
    if not cond:
        raise Fail(what)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--image", default="localhost/crownsmith:dev")
    ap.add_argument("--res", type=int, default=128, help="DPSR resolution of the requests")
    ap.add_argument("--clients", type=int, default=4, help="concurrent requests for the RSS and drain checks")
    ap.add_argument("--grace-s", type=int, default=40, help="podman stop timeout (SIGKILL after it)")
    ap.add_argument("--drain-timeout-s", type=float, default=30.0, help="CROWNSMITH_DRAIN_TIMEOUT_S")
    ap.add_argument("--max-start-s", type=float, default=3.0, help="limit for container start → SERVING")
    ap.add_argument("--env", "-e", action="append", default=[], metavar="KEY=VALUE",
                    help="extra environment of the container, e.g. CROWNSMITH_SESSIONS=1 (repeatable)")
    ap.add_argument("--no-closed-check", action="store_true",
                    help="only require a non-empty STL and QA watertight (the exact-coordinate edge check "
                    "is for the default resolution; at 256³ float32 STL vertices can coincide)")
    args = ap.parse_args()
    closed = (lambda data: len(data) > 84) if args.no_closed_check else stl_is_closed

    pb2, pb2_grpc = client.load_stubs()
    case = ROOT / "tests" / "data" / "sample_case"
    gport, mport = free_port(), free_port()
    name = f"crownsmith-smoke-{gport}"
    addr = f"127.0.0.1:{gport}"
    result: dict = {"image": args.image, "env": args.env}
    size = podman("image", "inspect", "--format", "{{.Size}}", args.image).stdout.strip()
    result["image_size_mb"] = round(int(size) / 1e6, 1)

    t_run = time.monotonic()
    podman(
        "run", "-d", "--name", name,
        "-p", f"127.0.0.1:{gport}:50051", "-p", f"127.0.0.1:{mport}:9090",
        "-e", f"CROWNSMITH_DRAIN_TIMEOUT_S={args.drain_timeout_s}",
        "--stop-timeout", str(args.grace_s),
        *[a for kv in args.env for a in ("-e", kv)],
        args.image,
    )
    t_started = time.monotonic()
    try:
        # 1. SERVING, timed.
        # Short reconnect backoff: gRPC's default (1 s) would dominate the measured start time.
        fast = [("grpc.initial_reconnect_backoff_ms", 20), ("grpc.min_reconnect_backoff_ms", 20),
                ("grpc.max_reconnect_backoff_ms", 50)]
        with grpc.insecure_channel(addr, options=fast) as ch:
            stub = health_pb2_grpc.HealthStub(ch)
            deadline = t_started + 60
            while True:
                try:
                    st = stub.Check(health_pb2.HealthCheckRequest(service=""), timeout=0.5).status
                    if st == health_pb2.HealthCheckResponse.SERVING:
                        break
                except grpc.RpcError:
                    pass
                state = podman("inspect", "--format", "{{.State.Status}}", name).stdout.strip()
                check(state == "running", f"container {state} before SERVING: {podman('logs', name, check=False).stderr}")
                check(time.monotonic() < deadline, "not SERVING within 60 s")
                time.sleep(0.02)
        t_serving = time.monotonic()
        result["start_to_serving_s"] = round(t_serving - t_started, 2)
        result["run_command_to_serving_s"] = round(t_serving - t_run, 2)
        boot = podman("logs", name, check=False)
        t_listen = log_time(boot.stdout + boot.stderr, "listening")
        t_ready = log_time(boot.stdout + boot.stderr, "SERVING")
        if t_listen and t_ready:
            result["server_listening_to_serving_s"] = round((t_ready - t_listen).total_seconds(), 2)
        check(result["start_to_serving_s"] <= args.max_start_s,
              f"start → SERVING took {result['start_to_serving_s']} s (limit {args.max_start_s} s)")

        # 2. The image's HEALTHCHECK (crownsmith health inside the container).
        hc = podman("healthcheck", "run", name, check=False)
        result["healthcheck_rc"] = hc.returncode
        check(hc.returncode == 0, f"podman healthcheck run failed: {hc.stdout} {hc.stderr}")

        pid = int(podman("inspect", "--format", "{{.State.Pid}}", name).stdout.strip())
        result["rss_idle_mib"] = round(rss_kib(pid, "VmRSS") / 1024, 1)

        # 3. One crown.
        req = client.request_from_case(pb2, case, resolution=args.res)
        with client.channel(addr) as ch:
            t = time.monotonic()
            resp = pb2_grpc.CrownsmithStub(ch).GenerateCrown(req, timeout=60)
            result["one_request_s"] = round(time.monotonic() - t, 3)
        stl = resp.crown.encoded.content
        check(len(stl) > 84 and closed(stl), f"crown STL is empty or not closed ({len(stl)} bytes)")
        check(resp.qa.mesh.watertight, "QA says the crown is not watertight")
        result["crown_bytes"] = len(stl)
        result["rss_after_one_mib"] = round(rss_kib(pid, "VmRSS") / 1024, 1)

        # 4. Peak RSS under concurrent requests (VmHWM of the server = PID 1 of the container).
        outcomes: list = [None] * args.clients

        def call(i: int) -> None:
            try:
                with client.channel(addr) as ch:
                    r = pb2_grpc.CrownsmithStub(ch).GenerateCrown(req, timeout=120)
                outcomes[i] = ("ok", closed(r.crown.encoded.content))
            except grpc.RpcError as e:  # noqa: PERF203
                outcomes[i] = ("error", f"{e.code().name}: {e.details()}")

        threads = [threading.Thread(target=call, args=(i,)) for i in range(args.clients)]
        t = time.monotonic()
        for th in threads:
            th.start()
        for th in threads:
            th.join(timeout=300)
        result["concurrent_wall_s"] = round(time.monotonic() - t, 2)
        check(all(o is not None and o[0] == "ok" and o[1] for o in outcomes), f"concurrent requests: {outcomes}")
        result["rss_peak_mib"] = round(rss_kib(pid, "VmHWM") / 1024, 1)

        # 5. SIGTERM while requests are in flight.
        outcomes = [None] * args.clients
        threads = [threading.Thread(target=call, args=(i,)) for i in range(args.clients)]
        for th in threads:
            th.start()
        t_wait = time.monotonic()
        while in_flight(mport) < 1 and time.monotonic() - t_wait < 10:
            time.sleep(0.01)
        result["in_flight_at_sigterm"] = in_flight(mport)
        check(result["in_flight_at_sigterm"] >= 1, "no request in flight to drain")
        t_stop = time.monotonic()
        stop = podman("stop", "-t", str(args.grace_s), name, check=False, timeout=args.grace_s + 30)
        result["stop_s"] = round(time.monotonic() - t_stop, 2)
        for th in threads:
            th.join(timeout=args.grace_s + 30)
        exit_code = int(podman("inspect", "--format", "{{.State.ExitCode}}", name).stdout.strip())
        logs = podman("logs", name, check=False)
        log_text = logs.stdout + logs.stderr
        result["exit_code"] = exit_code
        result["requests_during_drain"] = [o[0] if o else "missing" for o in outcomes]
        check(stop.returncode == 0, f"podman stop failed: {stop.stderr}")
        check(all(o is not None and o[0] == "ok" and o[1] for o in outcomes),
              f"a request did not complete with a closed crown during the drain: {outcomes}")
        check(exit_code == 0, f"container exit code {exit_code} after SIGTERM:\n{log_text[-2000:]}")
        check(result["stop_s"] < args.grace_s, f"stop took {result['stop_s']} s ≥ grace {args.grace_s} s (SIGKILLed)")
        check("drained" in log_text, f"no drain message in the log:\n{log_text[-2000:]}")
        result["ok"] = True
    except Fail as e:
        result["ok"] = False
        result["failure"] = str(e)
    finally:
        podman("rm", "-f", name, check=False)
    print(json.dumps(result, indent=2))
    return 0 if result["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())
