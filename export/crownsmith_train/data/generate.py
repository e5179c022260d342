"""``crownsmith-train generate-data``: write synthetic case folders (procedural or SSM-based).

Each case goes to ``OUT/<case_id>/`` in the ``crownsmith-case/1`` format; ``OUT/index.json`` lists the
cases (id, FDI, source, seed, augmentation). Case ``i`` uses seed ``S + i`` and the FDI
``fdi_list[i % len(fdi_list)]``, so runs are reproducible and every tooth type is covered evenly.
With ``--augment K`` each generated case is written ``1 + K`` times: as is and ``K`` times with the
thesis augmentation (``augment.py``).

Examples:
    crownsmith-train generate-data --source procedural --n 20 --seed 0 --fdi all --out generated/proc
    crownsmith-train generate-data --source ssm --n 200 --seed 1000 --fdi 36,46 --out generated/ssm --augment 2
    crownsmith-train generate-data --source ssm --shape-source ssm --n 300 --seed 1000 --out generated/v1  # model 1.1.0's data

``--source ssm`` builds crowns by ``--shape-source``: ``anatomical`` (default) carries the real crown
meshes of reference dentition 0 through SSM deformations (``anatomical.py``; dentition 1 is the real
held-out set, never used here); ``ssm`` rebuilds crowns from the SSM's 1,500 points (model 1.1.0).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

# generation is single-threaded numpy; multi-threaded BLAS only spins on the small products here
# (effective only when numpy is not imported yet, i.e. from the CLI)
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")


from crownsmith_train.data.case_io import Case, write_case  # noqa: E402
from crownsmith_train.data.dentition import ALL_FDI  # noqa: E402


def parse_fdi(text: str) -> list[int]:
    """``"all"`` or a comma list such as ``"36,46"`` → FDI numbers (validated against the 28 teeth)."""
    if text.strip().lower() == "all":
        return list(ALL_FDI)
    out = []
    for part in text.split(","):
        part = part.strip()
        if not part:
            continue
        try:
            f = int(part)
        except ValueError:
            raise argparse.ArgumentTypeError(f"--fdi: {part!r} is not a number; use e.g. 36,46 or all") from None
        if f not in ALL_FDI:
            raise argparse.ArgumentTypeError(
                f"--fdi: {f} is not supported (11–17, 21–27, 31–37, 41–47; no third molars)")
        out.append(f)
    if not out:
        raise argparse.ArgumentTypeError("--fdi: empty list")
    return out


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="crownsmith-train generate-data",
        description="Write synthetic crown cases (crownsmith-case/1 folders).",
        epilog="example: crownsmith-train generate-data --source ssm --n 100 --seed 0 --fdi all --out generated/ssm",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument("--source", choices=("procedural", "ssm"), required=True,
                    help="procedural: parametric teeth, no data needed; ssm: teeth sampled from ../shared/data/teeth-ssm")
    ap.add_argument("--n", type=int, required=True, help="number of base cases")
    ap.add_argument("--seed", type=int, default=0, help="seed of the first case (case i uses seed+i; default 0)")
    ap.add_argument("--fdi", type=parse_fdi, default=list(ALL_FDI), help="'all' (default) or a list like 36,46")
    ap.add_argument("--out", required=True, help="output folder (created)")
    ap.add_argument("--shape-source", choices=("anatomical", "ssm"), default="anatomical",
                    help="with --source ssm: anatomical (default; the real crown meshes of reference dentition 0 "
                         "varied by the SSM, model 2.0) or ssm (crowns rebuilt from the 1,500 SSM points on a "
                         "72 x 48 radial grid; reproduces the data of model 1.1.0)")
    ap.add_argument("--ssm-dir", default=None, help="teeth-ssm folder (default: ../shared/data/teeth-ssm from the repo root)")
    ap.add_argument("--augment", type=int, default=0, metavar="K",
                    help="also write K augmented copies of each case (translation ±0.2 mm, scale 0.8–1.2, rotation ±0.35 rad)")
    ap.add_argument("--crop-mm", type=float, default=0.0,
                    help="keep only the scan within this radius of the margin centroid (0 = whole arches, default)")
    ap.add_argument("--quiet", action="store_true", help="no per-case progress lines")
    return ap


def main(argv: list[str]) -> int:
    args = build_parser().parse_args(argv)
    if args.n < 1:
        print("error: --n must be >= 1", file=sys.stderr)
        return 2
    if args.augment < 0:
        print("error: --augment must be >= 0", file=sys.stderr)
        return 2
    if args.source == "ssm":
        from crownsmith_train.data import ssm

        try:
            ssm.load_ssm(args.ssm_dir)
        except ssm.SsmMissing as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 1

        if args.shape_source == "anatomical":
            from crownsmith_train.data import anatomical
            from crownsmith_train.data.case_io import CaseError

            try:  # the reference crowns must be there (else every case would be skipped one by one)
                anatomical.real_crown(anatomical.TRAIN_SOURCES[0], args.fdi[0], args.ssm_dir)
            except CaseError as exc:
                print(f"error: {exc}", file=sys.stderr)
                return 1

            def make(fdi: int, seed: int) -> Case:
                return anatomical.generate_case(fdi, seed, ssm_dir=args.ssm_dir, crop_mm=args.crop_mm)
        else:
            def make(fdi: int, seed: int) -> Case:
                return ssm.generate_case(fdi, seed, ssm_dir=args.ssm_dir, crop_mm=args.crop_mm)
    else:
        from crownsmith_train.data import procedural

        def make(fdi: int, seed: int) -> Case:
            return procedural.generate_case(fdi, seed, crop_mm=args.crop_mm)

    from crownsmith_train.data.augment import augment_case

    # "ssm" keeps the index of model 1.1.0's data unchanged; the anatomical data says so
    source_name = "ssm-anatomical" if args.source == "ssm" and args.shape_source == "anatomical" else args.source

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    index = []
    t0 = time.time()
    failures = 0
    for i in range(args.n):
        fdi = args.fdi[i % len(args.fdi)]
        seed = args.seed + i
        try:
            case = make(fdi, seed)
        except ValueError as exc:  # a degenerate random dentition: report and go on
            failures += 1
            print(f"[{i + 1}/{args.n}] tooth {fdi} seed {seed}: skipped ({exc})", file=sys.stderr)
            continue
        write_case(case, out / case.case_id)
        index.append({"case_id": case.case_id, "tooth_fdi": fdi, "source": source_name, "seed": seed, "augment": None})
        for k in range(args.augment):
            aseed = seed * 1000 + k
            aug = augment_case(case, seed=aseed)
            aug.case_id = f"{case.case_id}-aug{k}"
            write_case(aug, out / aug.case_id)
            index.append({"case_id": aug.case_id, "tooth_fdi": fdi, "source": source_name, "seed": seed,
                          "augment": {"seed": aseed, **aug.extra.get("augmentation", {})}})
        if not args.quiet:
            el = time.time() - t0
            print(f"[{i + 1}/{args.n}] {case.case_id}  ({el / (i + 1):.2f} s/case, {el:.0f} s)", flush=True)
    (out / "index.json").write_text(json.dumps({"source": source_name, "cases": index}, indent=1) + "\n")
    print(f"wrote {len(index)} cases to {out} in {time.time() - t0:.1f} s" + (f" ({failures} skipped)" if failures else ""))
    return 0 if index else 1


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
