"""Example Python client of the crownsmith gRPC API (``proto/crownsmith/v1/crownsmith.proto``).

Stubs are generated at run time from the proto (the API's single source) with ``grpcio-tools``,
so nothing generated is committed. Needs ``pip install grpcio grpcio-tools grpcio-health-checking``.

    python tests/python_client/client.py --addr 127.0.0.1:50051 --case tests/data/sample_case -o crown.stl

Coordinates are millimetres in the scanner frame; the crown comes back in the same frame.
"""

from __future__ import annotations

import argparse
import importlib
import json
import pathlib
import sys
import tempfile
from types import ModuleType

import grpc

ROOT = pathlib.Path(__file__).resolve().parents[2]
PROTO_DIR = ROOT / "proto"
#: gRPC's default 4 MiB limit is too small for arches and crowns; the server allows 64 MiB.
MAX_MESSAGE_BYTES = 64 * 1024 * 1024


def load_stubs(out_dir: str | None = None) -> tuple[ModuleType, ModuleType]:
    """Generate ``crownsmith_pb2`` / ``crownsmith_pb2_grpc`` from the proto and import them."""
    from grpc_tools import protoc

    out = pathlib.Path(out_dir or tempfile.mkdtemp(prefix="crownsmith_stubs_"))
    rc = protoc.main(
        [
            "protoc",
            f"-I{PROTO_DIR}",
            f"--python_out={out}",
            f"--grpc_python_out={out}",
            str(PROTO_DIR / "crownsmith" / "v1" / "crownsmith.proto"),
        ]
    )
    if rc != 0:
        raise RuntimeError(f"protoc failed with exit code {rc}")
    if str(out) not in sys.path:
        sys.path.insert(0, str(out))
    pb2 = importlib.import_module("crownsmith.v1.crownsmith_pb2")
    pb2_grpc = importlib.import_module("crownsmith.v1.crownsmith_pb2_grpc")
    return pb2, pb2_grpc


def channel(addr: str) -> grpc.Channel:
    """An insecure channel with the message limits raised to 64 MiB both ways."""
    return grpc.insecure_channel(
        addr,
        options=[
            ("grpc.max_receive_message_length", MAX_MESSAGE_BYTES),
            ("grpc.max_send_message_length", MAX_MESSAGE_BYTES),
        ],
    )


def read_margin(path: pathlib.Path) -> list[tuple[float, float, float]]:
    """``margin_line.xyz``: one ``x y z`` per line, mm."""
    pts = []
    for line in path.read_text().splitlines():
        line = line.strip()
        if line and not line.startswith("#"):
            x, y, z = (float(v) for v in line.split())
            pts.append((x, y, z))
    return pts


def request_from_case(pb2: ModuleType, case_dir: pathlib.Path, resolution: int = 0):
    """A ``GenerateCrownRequest`` from a ``crownsmith-case/1`` folder (meshes sent as file bytes)."""
    meta = json.loads((case_dir / "case.json").read_text())

    def mesh(key: str):
        return pb2.Mesh(encoded=pb2.EncodedMesh(content=(case_dir / meta[key]).read_bytes()))

    return pb2.GenerateCrownRequest(
        master_arch=mesh("master_arch"),
        antagonist_arch=mesh("antagonist_arch"),
        die=mesh("die"),
        margin_line=[pb2.Point3(x=x, y=y, z=z) for x, y, z in read_margin(case_dir / meta["margin_line"])],
        tooth_fdi=int(meta.get("tooth_fdi", 0)),
        options=pb2.GenerateOptions(dpsr_resolution=resolution),
        request_id=str(meta.get("case_id", case_dir.name)),
    )


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--addr", default="127.0.0.1:50051", help="server address host:port")
    ap.add_argument("--case", type=pathlib.Path, default=ROOT / "tests" / "data" / "sample_case")
    ap.add_argument("-o", "--output", type=pathlib.Path, default=pathlib.Path("crown.stl"))
    ap.add_argument("--res", type=int, default=0, help="DPSR resolution (0 = the model's default)")
    ap.add_argument("--timeout", type=float, default=30.0, help="deadline, seconds")
    args = ap.parse_args()

    pb2, pb2_grpc = load_stubs()
    with channel(args.addr) as ch:
        stub = pb2_grpc.CrownsmithStub(ch)
        info = stub.GetModelInfo(pb2.GetModelInfoRequest(), timeout=args.timeout)
        print(f"model {info.model.name} {info.model.version} sha256 {info.model.sha256[:12]}…")
        resp = stub.GenerateCrown(request_from_case(pb2, args.case, args.res), timeout=args.timeout)
    args.output.write_bytes(resp.crown.encoded.content)
    qa = resp.qa
    print(f"crown: {args.output} ({len(resp.crown.encoded.content)} bytes), {resp.timings.total_ms:.0f} ms")
    print(f"  watertight {qa.mesh.watertight}, volume {qa.mesh.volume_mm3:.1f} mm³")
    print(f"  margin fit mean {qa.margin_fit.mean_mm:.3f} mm, max {qa.margin_fit.max_mm:.3f} mm")
    print(f"  occlusal min distance {qa.occlusal.min_signed_distance_mm:.3f} mm, penetration {qa.occlusal.penetration}")
    for w in resp.warnings:
        print(f"  warning: {w}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
