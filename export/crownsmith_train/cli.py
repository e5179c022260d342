"""Command line entry point: ``crownsmith-train <command> [args]``.

Each command lives in its own module exposing ``main(argv: list[str]) -> int`` (or the function named
after ``module:``); modules are
imported lazily so that ``generate-data`` does not pay for importing torch.
"""

from __future__ import annotations

import importlib
import sys

COMMANDS: dict[str, tuple[str, str]] = {
    "generate-data": ("crownsmith_train.data.generate", "write case folders (procedural or SSM-based)"),
    "train": ("crownsmith_train.train", "train the crown-completion model from a YAML config"),
    "evaluate": ("crownsmith_train.evaluate", "evaluate a checkpoint or ONNX model against the template baseline"),
    "export": ("crownsmith_train.export", "export a checkpoint to ONNX + manifest and check parity"),
    "render": ("crownsmith_train.data.render", "render case folders to PNG"),
    "sheet": ("crownsmith_train.data.sheet", "PNG sheets of anatomical training crowns per FDI"),
    "heldout-data": ("crownsmith_train.heldout:main_data", "write the real held-out set (reference dentition 1)"),
    "heldout-eval": ("crownsmith_train.heldout:main_eval", "template baseline (and a model) per tooth group on it"),
    "compare": ("crownsmith_train.data.compare", "PNG of generated crowns next to the real ones"),
    "stress-data": ("crownsmith_train.data.stress:main_data", "write stress variants of case folders (closed/dense/noisy dies, rotations, deep bites)"),
    "stress-table": ("crownsmith_train.data.stress:main_table", "per-variant, per-check table of a batch over a stress set"),
    "record-heldout": ("crownsmith_train.heldout:main_record", "record the real held-out results and targets in a manifest"),
}


def usage() -> str:
    lines = ["usage: crownsmith-train <command> [args]", "", "commands:"]
    for name, (_, help_text) in COMMANDS.items():
        lines.append(f"  {name:<14} {help_text}")
    lines.append("")
    lines.append("Run `crownsmith-train <command> --help` for the options of one command.")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if not args or args[0] in ("-h", "--help"):
        print(usage())
        return 0 if args else 2
    name, rest = args[0], args[1:]
    if name not in COMMANDS:
        print(f"error: unknown command {name!r}\n\n{usage()}", file=sys.stderr)
        return 2
    target, _, func = COMMANDS[name][0].partition(":")
    module = importlib.import_module(target)
    return int(getattr(module, func or "main")(rest) or 0)


if __name__ == "__main__":
    raise SystemExit(main())
