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

``--source ssm`` builds crowns by ``--shape-source``: ``anatomical`` (default) carries real crown
meshes through SSM deformations (``anatomical.py``): those of reference dentition 0, and with
``--sources 0,2`` also the upper teeth of the labelled scan real-arch-example (dentition 1 is the
real held-out set, never used here); ``ssm`` rebuilds crowns from the SSM's 1,500 points (model 1.1.0).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from dataclasses import dataclass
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


#: Factor on the SSM's pose covariance of the training dentitions (models 1.1–2.2 were trained with it).
DEFAULT_POSE_SCALE = 0.35


@dataclass(frozen=True)
class _Job:
    """One base case to write (and its augmented copies): everything a worker process needs."""

    source: str
    shape_source: str
    ssm_dir: str | None
    crop_mm: float
    augment: int
    out: str
    fdi: int
    seed: int
    pose_scale: float = DEFAULT_POSE_SCALE
    sources: tuple[int, ...] = (0,)
    keep_cap: bool = False
    margin_above: tuple[float, float] = (0.3, 0.8)


def parse_margin_above(text: str) -> tuple[float, float]:
    """``--margin-above LO,HI``: the range (mm) of the margin's height above the gingiva line."""
    try:
        lo, hi = (float(t) for t in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected LO,HI in mm, e.g. 0.3,0.8") from None
    if not 0.0 <= lo <= hi <= 5.0:
        raise argparse.ArgumentTypeError(f"{text!r}: expected 0 <= LO <= HI <= 5 mm")
    return lo, hi


def parse_sources(text: str) -> tuple[int, ...]:
    """``--sources``: a comma list of real crown sources, e.g. ``0`` or ``0,2`` (argparse type)."""
    from crownsmith_train.data.anatomical import HELDOUT_SOURCE, TRAIN_SOURCES

    try:
        out = tuple(dict.fromkeys(int(t) for t in text.split(",") if t.strip()))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected a comma list of sources like 0,2") from None
    if not out:
        raise argparse.ArgumentTypeError("expected at least one source")
    bad = [s for s in out if s not in TRAIN_SOURCES]
    if bad:
        raise argparse.ArgumentTypeError(
            f"source {bad[0]}: training may draw from {', '.join(map(str, TRAIN_SOURCES))} only "
            f"(0 = teeth-ssm dentition 0, 2 = the upper teeth of real-arch-example; "
            f"{HELDOUT_SOURCE} is the real held-out set)")
    return out


def _source_name(source: str, shape_source: str) -> str:
    """The index's ``source``: "ssm" keeps the index of model 1.1.0's data unchanged; the anatomical
    data says so."""
    return "ssm-anatomical" if source == "ssm" and shape_source == "anatomical" else source


def _make_case(job: _Job) -> Case:
    if job.source == "ssm":
        if job.shape_source == "anatomical":
            from crownsmith_train.data import anatomical

            return anatomical.generate_case(job.fdi, job.seed, ssm_dir=job.ssm_dir, crop_mm=job.crop_mm,
                                            pose_scale=job.pose_scale, sources=job.sources,
                                            keep_cap=job.keep_cap, margin_above_mm=job.margin_above)
        from crownsmith_train.data import ssm

        return ssm.generate_case(job.fdi, job.seed, ssm_dir=job.ssm_dir, crop_mm=job.crop_mm,
                                 pose_scale=job.pose_scale)
    from crownsmith_train.data import procedural

    return procedural.generate_case(job.fdi, job.seed, crop_mm=job.crop_mm)


def _run_job(job: _Job) -> tuple[list[dict[str, object]], str | None]:
    """Write one case and its augmented copies; ``(index rows, None)``, or ``([], why)`` when the
    random dentition was degenerate (``ValueError``)."""
    from crownsmith_train.data.augment import augment_case

    source_name = _source_name(job.source, job.shape_source)
    try:
        case = _make_case(job)
    except ValueError as exc:
        return [], str(exc)
    out = Path(job.out)
    write_case(case, out / case.case_id)
    rows: list[dict[str, object]] = [{"case_id": case.case_id, "tooth_fdi": job.fdi, "source": source_name,
                                      "seed": job.seed, "augment": None}]
    for k in range(job.augment):
        aseed = job.seed * 1000 + k
        aug = augment_case(case, seed=aseed)
        aug.case_id = f"{case.case_id}-aug{k}"
        write_case(aug, out / aug.case_id)
        rows.append({"case_id": aug.case_id, "tooth_fdi": job.fdi, "source": source_name, "seed": job.seed,
                     "augment": {"seed": aseed, **aug.extra.get("augmentation", {})}})
    return rows, None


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
    ap.add_argument("--pose-scale", type=float, default=DEFAULT_POSE_SCALE,
                    help="with --source ssm: each tooth's pose (position and inclination) is drawn from the SSM's "
                         "pose covariance times this factor (default 0.35, the data of models 1.1–2.2; 1 = the "
                         "natural variation of the SSM's dentitions)")
    ap.add_argument("--sources", type=parse_sources, default=(0,), metavar="LIST",
                    help="with --shape-source anatomical: the real crowns each case's dentition is drawn from, "
                         "one per case at random: 0 = teeth-ssm reference dentition 0 (default, the data of "
                         "models 2.0–2.3), 2 = the upper teeth of ../shared/data/real-arch-example (upper "
                         "teeth only; their lower jaw comes from 0); e.g. 0,2")
    ap.add_argument("--keep-cervical-caps", action="store_true",
                    help="with --shape-source anatomical: keep the cervical caps that close the reference crowns "
                         "(the data of models 2.0–2.3; the margin of an oblique cap then lands on it, inside the "
                         "crown). Default: caps removed, the margin lies on the crown's wall")
    ap.add_argument("--margin-above", type=parse_margin_above, default=(0.3, 0.8), metavar="LO,HI",
                    help="with --shape-source anatomical: the margin's height above the gingiva line is drawn "
                         "uniformly from LO–HI mm (default 0.3,0.8; recipe 2.5.0 uses 0.3,2.5: margins higher "
                         "on the crown, wider, with less crown above them)")
    ap.add_argument("--jobs", type=int, default=1,
                    help="cases generated in parallel processes (default 1); the cases and the index do not depend on it")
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
    if args.jobs < 1:
        print("error: --jobs must be >= 1", file=sys.stderr)
        return 2
    if not 0.0 <= args.pose_scale <= 2.0:
        print(f"error: --pose-scale {args.pose_scale}: expected 0–2 (1 = the SSM's natural pose variation)",
              file=sys.stderr)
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

            try:  # the real crowns must be there (else every case would be skipped one by one)
                for src in args.sources:
                    fdi = 11 if src == anatomical.ARCH_EXAMPLE_SOURCE else args.fdi[0]
                    anatomical.real_crown(src, fdi, args.ssm_dir)
            except CaseError as exc:
                print(f"error: {exc}", file=sys.stderr)
                return 1

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    jobs = [_Job(args.source, args.shape_source, args.ssm_dir, args.crop_mm, args.augment, str(out),
                 args.fdi[i % len(args.fdi)], args.seed + i, args.pose_scale, args.sources,
                 args.keep_cervical_caps, args.margin_above) for i in range(args.n)]
    index: list[dict[str, object]] = []
    t0 = time.time()
    failures = 0
    pool = None
    if args.jobs > 1:
        import multiprocessing

        pool = multiprocessing.get_context("fork").Pool(args.jobs)
        results = pool.imap(_run_job, jobs)  # in case order: the index does not depend on --jobs
    else:
        results = map(_run_job, jobs)
    try:
        for i, (job, (rows, error)) in enumerate(zip(jobs, results)):
            if error is not None:  # a degenerate random dentition: report and go on
                failures += 1
                print(f"[{i + 1}/{args.n}] tooth {job.fdi} seed {job.seed}: skipped ({error})", file=sys.stderr)
                continue
            index.extend(rows)
            if not args.quiet:
                el = time.time() - t0
                print(f"[{i + 1}/{args.n}] {rows[0]['case_id']}  ({el / (i + 1):.2f} s/case, {el:.0f} s)", flush=True)
    finally:
        if pool is not None:
            pool.close()
            pool.join()
    source_name = _source_name(args.source, args.shape_source)
    (out / "index.json").write_text(json.dumps({"source": source_name, "cases": index}, indent=1) + "\n")
    print(f"wrote {len(index)} cases to {out} in {time.time() - t0:.1f} s" + (f" ({failures} skipped)" if failures else ""))
    return 0 if index else 1


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
