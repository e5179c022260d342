"""The crownsmith server called by a Python grpcio client generated from the same proto.

Starts the real ``crownsmith serve`` binary on free 127.0.0.1 ports (``CROWNSMITH_BIN``, default
``target/release/crownsmith`` then ``target/debug/crownsmith``) with the model in
``CROWNSMITH_TEST_MODEL`` (default: the tiny fixture model ``crates/model/tests/data``), and checks
health NOT_SERVING/SERVING, model info, a real crown from ``tests/data/sample_case``, an
INVALID_ARGUMENT naming the field, and the graceful drain on SIGTERM.
"""

from __future__ import annotations

import os
import pathlib
import signal
import socket
import struct
import subprocess
import sys
import time

import grpc
import pytest
from grpc_health.v1 import health_pb2, health_pb2_grpc

sys.path.insert(0, str(pathlib.Path(__file__).parent))
import client  # noqa: E402

ROOT = client.ROOT


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _binary() -> pathlib.Path:
    env = os.environ.get("CROWNSMITH_BIN")
    if env:
        return pathlib.Path(env)
    for p in (ROOT / "target" / "release" / "crownsmith", ROOT / "target" / "debug" / "crownsmith"):
        if p.exists():
            return p
    pytest.skip("crownsmith binary not built (cargo build -p crownsmith-cli); set CROWNSMITH_BIN")


@pytest.fixture(scope="module")
def stubs():
    return client.load_stubs()


@pytest.fixture(scope="module")
def server():
    port, mport = _free_port(), _free_port()
    model = os.environ.get("CROWNSMITH_TEST_MODEL", str(ROOT / "crates" / "model" / "tests" / "data"))
    proc = subprocess.Popen(
        [str(_binary()), "--log", "info", "serve", "--listen", f"127.0.0.1:{port}",
         "--metrics-listen", f"127.0.0.1:{mport}", "--model", model, "--sessions", "1"],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
    )
    addr = f"127.0.0.1:{port}"
    statuses = []
    with grpc.insecure_channel(addr) as ch:
        health = health_pb2_grpc.HealthStub(ch)
        deadline = time.time() + 60
        while time.time() < deadline:
            assert proc.poll() is None, proc.stdout.read().decode() if proc.stdout else "server exited"
            try:
                st = health.Check(health_pb2.HealthCheckRequest(service=""), timeout=1).status
                statuses.append(st)
                if st == health_pb2.HealthCheckResponse.SERVING:
                    break
            except grpc.RpcError:
                pass
            time.sleep(0.05)
    yield {"addr": addr, "proc": proc, "statuses": statuses, "metrics_port": mport}
    if proc.poll() is None:
        proc.kill()
        proc.wait()


def test_health_reaches_serving_and_never_reports_unknown(server):
    assert server["statuses"], "health never answered"
    assert server["statuses"][-1] == health_pb2.HealthCheckResponse.SERVING
    allowed = {health_pb2.HealthCheckResponse.NOT_SERVING, health_pb2.HealthCheckResponse.SERVING}
    assert set(server["statuses"]) <= allowed


def test_model_info(server, stubs):
    pb2, pb2_grpc = stubs
    with client.channel(server["addr"]) as ch:
        info = pb2_grpc.CrownsmithStub(ch).GetModelInfo(pb2.GetModelInfoRequest(), timeout=10)
    assert len(info.model.sha256) == 64
    assert info.contract in {"crown-completion-v1", "crown-completion-v2"}
    shapes = {t.name: list(t.shape) for t in info.inputs}
    assert shapes["context"] == [-1, 2048, 6] and shapes["margin"] == [-1, 128, 3]
    if info.contract == "crown-completion-v2":
        assert shapes["fdi"] == [-1], shapes


def _stl_is_closed(data: bytes) -> bool:
    """Binary STL: every undirected edge (by exact vertex coordinates) used by exactly 2 facets."""
    (n,) = struct.unpack_from("<I", data, 80)
    assert len(data) == 84 + 50 * n
    edges: dict[tuple, int] = {}
    for i in range(n):
        vals = struct.unpack_from("<12f", data, 84 + 50 * i)
        v = [vals[3:6], vals[6:9], vals[9:12]]
        for a, b in ((0, 1), (1, 2), (2, 0)):
            key = tuple(sorted((v[a], v[b])))
            edges[key] = edges.get(key, 0) + 1
    return n > 0 and all(c == 2 for c in edges.values())


def test_generate_crown_from_the_sample_case(server, stubs):
    pb2, pb2_grpc = stubs
    req = client.request_from_case(pb2, ROOT / "tests" / "data" / "sample_case", resolution=64)
    with client.channel(server["addr"]) as ch:
        resp = pb2_grpc.CrownsmithStub(ch).GenerateCrown(req, timeout=60)
    assert resp.request_id == req.request_id
    assert resp.crown.encoded.format == pb2.MESH_FORMAT_STL_BINARY
    assert _stl_is_closed(resp.crown.encoded.content)
    assert resp.qa.mesh.watertight and resp.qa.mesh.manifold and resp.qa.mesh.volume_mm3 > 0
    assert resp.qa.margin_fit.max_mm >= resp.qa.margin_fit.mean_mm >= resp.qa.margin_fit.min_mm >= 0
    assert resp.qa.occlusal.contact_class != pb2.OCCLUSAL_CLASS_UNSPECIFIED
    assert resp.timings.total_ms > 0 and resp.timings.dpsr_ms > 0
    assert len(resp.model.sha256) == 64


def test_three_point_margin_is_invalid_argument_naming_the_field(server, stubs):
    pb2, pb2_grpc = stubs
    req = client.request_from_case(pb2, ROOT / "tests" / "data" / "sample_case", resolution=64)
    del req.margin_line[3:]
    with client.channel(server["addr"]) as ch, pytest.raises(grpc.RpcError) as e:
        pb2_grpc.CrownsmithStub(ch).GenerateCrown(req, timeout=30)
    assert e.value.code() == grpc.StatusCode.INVALID_ARGUMENT
    assert "margin_line" in e.value.details()


def test_metrics_endpoint_counts_requests(server):
    import urllib.request

    text = urllib.request.urlopen(f"http://127.0.0.1:{server['metrics_port']}/metrics", timeout=5).read().decode()
    assert 'crownsmith_requests_total{code="Ok",method="GenerateCrown"' in text
    assert "crownsmith_stage_seconds_bucket" in text


def test_sigterm_drains_and_exits_cleanly(server):
    proc = server["proc"]
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(timeout=30) == 0
