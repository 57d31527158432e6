"""Placeholder for the validation cases (issue 5, item 1), built on another branch.

Only the two types the study needs live here, so `flowtex study` and its tests run before
that branch lands; its module replaces this file whole.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable


@dataclass(frozen=True)
class Settings:
    solver: str = "neighbor"
    particle_count: int = 2000
    field_resolution: int = 256
    time_step_factor: float = 1.0


@dataclass
class CaseResult:
    case: str
    settings: Settings
    error: float
    errors: dict[str, float]
    wall_seconds: float
    steps: int
    details: dict


CASES: dict[str, Callable[[Settings, str], CaseResult]] = {}
