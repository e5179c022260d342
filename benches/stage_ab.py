#!/usr/bin/env python3
"""Per-stage A/B of two `crownsmith` builds on the same case folders, same run, same machine.

Runs `crownsmith generate` for every case with build A and build B in turn (A B A B …, so a
drift of the machine's speed hits both alike), reads each report's `timings_ms` and prints,
per stage, the median over all runs of A and of B and the ratio A/B (< 1: A is faster).
Process start-up and model loading are outside the stage figures; `wall` is the whole process.

Build the baseline from a commit in its own worktree and target folder, e.g.:

    git worktree add /tmp/crownsmith-base <commit>
    (cd /tmp/crownsmith-base && CARGO_TARGET_DIR=/tmp/crownsmith-base-target \\
        cargo build --release -p crownsmith-cli)
    python3 benches/stage_ab.py --a target/release/crownsmith \\
        --b /tmp/crownsmith-base-target/release/crownsmith --cases generated/heldout-real-v2 --runs 1

ORT_DYLIB_PATH must point to ONNX Runtime (see README). Extra `generate` options go after `--`.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

STAGES = ["validate", "context", "infer", "dpsr", "finish", "adapt", "qa", "total"]


def run_one(binary: str, case: Path, out_dir: Path, extra: list[str]) -> dict[str, float]:
    """One `generate` of `case`; its stage timings (ms) and the process's wall time."""
    out = out_dir / f"{case.name}.stl"
    start = time.monotonic()
    done = subprocess.run(
        [binary, "generate", "--case", str(case), "-o", str(out), *extra],
        capture_output=True,
        text=True,
    )
    wall = (time.monotonic() - start) * 1e3
    if done.returncode != 0:
        raise SystemExit(f"{binary} failed on {case}: {done.stderr.strip()[-400:]}")
    report = json.loads(out.with_suffix(".report.json").read_text())
    timings = {k: float(v) for k, v in report["timings_ms"].items()}
    timings["wall"] = wall
    return timings


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--a", required=True, help="crownsmith binary A (this release)")
    ap.add_argument("--b", required=True, help="crownsmith binary B (the baseline)")
    ap.add_argument("--cases", required=True, type=Path, help="folder of case folders")
    ap.add_argument("--runs", type=int, default=1, help="runs per case and build (default 1)")
    ap.add_argument("--limit", type=int, default=0, help="first N cases only (0 = all)")
    ap.add_argument("extra", nargs="*", help="options passed to both `generate` runs")
    args = ap.parse_args()
    cases = sorted(p for p in args.cases.iterdir() if (p / "case.json").is_file())
    if args.limit:
        cases = cases[: args.limit]
    if not cases:
        print(f"no case folders (with case.json) under {args.cases}", file=sys.stderr)
        return 2
    got: dict[str, dict[str, list[float]]] = {"A": {}, "B": {}}
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)
        for i, case in enumerate(cases):
            for _ in range(args.runs):
                for side, binary in (("A", args.a), ("B", args.b)):
                    for k, v in run_one(binary, case, out, args.extra).items():
                        got[side].setdefault(k, []).append(v)
            print(f"[{i + 1}/{len(cases)}] {case.name}", file=sys.stderr)
    print(f"{len(cases)} cases × {args.runs} runs; A = {args.a}, B = {args.b}")
    print(f"{'stage':<10} {'A ms':>9} {'B ms':>9} {'A/B':>6}")
    for k in [*STAGES, "wall"]:
        a, b = got["A"].get(k), got["B"].get(k)
        if not a or not b:
            continue
        ma, mb = statistics.median(a), statistics.median(b)
        ratio = ma / mb if mb > 0 else float("nan")
        print(f"{k:<10} {ma:9.1f} {mb:9.1f} {ratio:6.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
