"""What a lesson's experiment returns, and the small helpers the experiments share."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from app.core.params import LabParams, apply_patch


@dataclass
class RunResult:
    """Plain numbers a check may read (``run.*``), and curves to look at."""

    values: dict[str, Any]
    series: dict[str, list[float]] = field(default_factory=dict)


def with_patch(params: LabParams, patch: dict[str, Any] | None) -> LabParams:
    return apply_patch(params, patch) if patch else params


def thin(t: list[float], y: list[float], points: int = 300) -> tuple[list[float], list[float]]:
    """About ``points`` samples of a curve, rounded for the browser."""
    k = max(1, len(t) // points)
    return [round(v, 5) for v in t[::k]], [round(v, 5) for v in y[::k]]
