#!/usr/bin/env python3
"""Side-by-side timings of crownsmith's surface stage against the reference methods, in one run
on one machine with one thread count, printed as a table of ratios.

Rows (20,000 oriented points on a sphere of radius 0.3 in the unit cube, σ = 2):
  - Rust DPSR (crates/dpsr, `dpsr_timing` example) vs the PyTorch DPSR of the same conventions
    (export/crownsmith_train/dpsr.py) on CPU,
  - Rust DPSR vs its own four 3-D FFTs (the floor),
  - Rust marching cubes vs scikit-image `marching_cubes` on the same ψ grid,
  - Open3D screened Poisson (depth 7 / 8) on the same points, when open3d imports.
Also the peak resident memory of a Rust process doing one DPSR solve.

Usage (from the repository root, after `cargo build --release -p crownsmith-dpsr --example dpsr_timing`):
  .venv/bin/python benches/compare_anchors.py [--threads 2] [--repeats 5] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "export"))


def sphere(n: int):
    import numpy as np

    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    r = np.sqrt(1.0 - z * z)
    t = np.pi * (3.0 - np.sqrt(5.0)) * (i - 0.5)
    d = np.stack([r * np.cos(t), r * np.sin(t), z], axis=1)
    return (0.5 + 0.3 * d).astype(np.float32), d.astype(np.float32)


def median_time(fn, repeats: int) -> float:
    fn()  # warm-up
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t) * 1e3)
    return statistics.median(times)


def rust_probe(res: int, points: int, repeats: int, threads: int, only_solve: bool = False) -> dict:
    exe = ROOT / "target" / "release" / "examples" / "dpsr_timing"
    if not exe.exists():
        sys.exit(f"error: {exe} is missing; build it with `cargo build --release -p crownsmith-dpsr --example dpsr_timing`")
    env = dict(os.environ, RAYON_NUM_THREADS=str(threads))
    cmd = [str(exe), str(res), str(points), str(repeats)] + (["--only-solve"] if only_solve else [])
    out = subprocess.run(cmd, env=env, check=True, capture_output=True, text=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--points", type=int, default=20_000)
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()

    import numpy as np
    import torch
    from skimage.measure import marching_cubes as sk_mc

    from crownsmith_train.dpsr import dpsr as torch_dpsr

    torch.set_num_threads(args.threads)
    pts, nrm = sphere(args.points)
    tp, tn = torch.from_numpy(pts)[None], torch.from_numpy(nrm)[None]
    rows = []
    results: dict = {"threads": args.threads, "points": args.points, "torch": torch.__version__}
    for res in (128, 256):
        rust = rust_probe(res, args.points, args.repeats, args.threads)
        with torch.no_grad():
            t_torch = median_time(lambda: torch_dpsr(tp, tn, res, 2.0), args.repeats)
            psi = torch_dpsr(tp, tn, res, 2.0)[0].numpy()
        t_sk = median_time(lambda: sk_mc(psi, 0.0), args.repeats)
        results[str(res)] = {"rust": rust, "torch_dpsr_ms": t_torch, "skimage_mc_ms": t_sk}
        rows.append((f"DPSR {res}³: PyTorch / Rust", t_torch, rust["dpsr_ms"], t_torch / rust["dpsr_ms"], "≥ 3"))
        rows.append((f"DPSR {res}³: Rust / its 4 FFTs", rust["dpsr_ms"], rust["fft4_ms"], rust["dpsr_ms"] / rust["fft4_ms"], "≤ 1.5"))
        rows.append((f"MC {res}³: scikit-image / Rust", t_sk, rust["mc_ms"], t_sk / rust["mc_ms"], "≥ 2 at 256³"))
    mem = rust_probe(256, args.points, 1, args.threads, only_solve=True)["peak_rss_mb_after_solve"]
    results["peak_rss_mb_dpsr_256"] = mem
    try:
        import open3d as o3d

        pc = o3d.geometry.PointCloud()
        pc.points = o3d.utility.Vector3dVector(pts.astype(np.float64))
        pc.normals = o3d.utility.Vector3dVector(nrm.astype(np.float64))
        for depth, res in ((7, 128), (8, 256)):
            t = median_time(lambda: o3d.geometry.TriangleMesh.create_from_point_cloud_poisson(pc, depth=depth), max(1, args.repeats // 2))
            r = results[str(res)]["rust"]["dpsr_ms"] + results[str(res)]["rust"]["mc_ms"]
            results[f"open3d_depth{depth}_ms"] = t
            rows.append((f"Open3D Poisson d{depth} / Rust DPSR+MC {res}³", t, r, t / r, "(reference)"))
    except Exception as e:  # open3d is optional: it needs libusb-1.0-0
        print(f"(open3d skipped: {e})")

    print(f"\nthreads={args.threads} points={args.points} repeats={args.repeats} torch={torch.__version__}")
    print(f"{'comparison':<40} {'A ms':>10} {'B ms':>10} {'A/B':>8}  target")
    for name, a, b, ratio, target in rows:
        print(f"{name:<40} {a:>10.1f} {b:>10.1f} {ratio:>8.2f}  {target}")
    print(f"{'peak RSS, one DPSR 256³ solve (MB)':<40} {mem:>10.1f} {'':>10} {'':>8}  ≤ 600")
    if args.json:
        args.json.write_text(json.dumps(results, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
