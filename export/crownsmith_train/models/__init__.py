"""Model registry: ``build_model(name, params)`` and the ONNX eval wrapper.

Register a new architecture by adding ``name: (ModelClass, ConfigClass)`` to :data:`REGISTRY`;
the config class is a dataclass whose fields are the YAML ``model.params``.
"""

from __future__ import annotations

from dataclasses import fields
from typing import Any

import torch
from torch import nn

from .pointr_lite import PointrLite, PointrLiteConfig

REGISTRY: dict[str, tuple[type[nn.Module], type]] = {
    "pointr_lite": (PointrLite, PointrLiteConfig),
}

__all__ = ["REGISTRY", "build_model", "EvalGraph", "takes_fdi"]


def build_model(name: str, params: dict[str, Any] | None = None) -> nn.Module:
    """Instantiate a registered model from its name and a dict of config fields.

    Raises ``KeyError`` naming the registered models, or ``TypeError`` naming an unknown field.
    """
    if name not in REGISTRY:
        raise KeyError(f"unknown model {name!r}; registered: {sorted(REGISTRY)}")
    cls, cfg_cls = REGISTRY[name]
    params = dict(params or {})
    known = {f.name for f in fields(cfg_cls)}
    unknown = set(params) - known
    if unknown:
        raise TypeError(f"model {name!r}: unknown params {sorted(unknown)}; known: {sorted(known)}")
    return cls(cfg_cls(**params))


def takes_fdi(model: nn.Module) -> bool:
    """Whether the model's eval graph has the ``fdi`` input (contract crown-completion-v2)."""
    return bool(getattr(getattr(model, "cfg", None), "fdi_input", False))


class EvalGraph(nn.Module):
    """The exported graph.

    crown-completion-v1: ``(context [B,2048,6], margin [B,128,3]) → (points, normals)``;
    crown-completion-v2 (``fdi_input``): ``(context, margin, fdi [B] int64) → (points, normals)``,
    ``fdi`` = the request's FDI tooth number, 0 = unknown (the in-graph classifier picks the
    template then).
    """

    def __init__(self, model: nn.Module) -> None:
        super().__init__()
        self.model = model

    def forward(
        self, context: torch.Tensor, margin: torch.Tensor, fdi: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        slot = self.model.fdi_slot(fdi) if fdi is not None and takes_fdi(self.model) else None
        out = self.model(context, margin, slot)
        return out["points"], out["normals"]
