"""Training entry point (filled in below): config loading."""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

import yaml

CONFIG_DIR = Path(__file__).resolve().parent / "configs"
DEFAULT_CONFIG = CONFIG_DIR / "default.yaml"


def deep_merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    """``over`` layered on ``base``: nested dicts merge, everything else replaces."""
    out = copy.deepcopy(base)
    for k, v in (over or {}).items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = deep_merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


def load_config(path: str | Path | None = None) -> dict[str, Any]:
    """``configs/default.yaml`` with the YAML at ``path`` layered over it."""
    base = yaml.safe_load(DEFAULT_CONFIG.read_text())
    if path is None or Path(path).resolve() == DEFAULT_CONFIG.resolve():
        return base
    return deep_merge(base, yaml.safe_load(Path(path).read_text()) or {})
