"""FusionState: the resumable state of a FusionFilter, JSON-safe.

It holds everything that evolves (orientation factors, bias and its covariance, filter
memories, detector timers, counters) and the output (tare) offset, but no tuning
parameters and no derived coefficients: restoring a state into a filter built with the
same FusionParams and mode resumes with identical results.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .layout import STATE

__all__ = ["FusionState"]


@dataclass(frozen=True)
class FusionState:
    """mode: the requested mode; tare: (w, x, y, z) output offset, q_out = tare * q;
    values: the filter state, one float per name of ``layout.STATE.names``."""

    mode: str
    tare: tuple[float, float, float, float]
    values: tuple[float, ...]

    def __post_init__(self) -> None:
        if len(self.values) != len(STATE.names):
            raise ValueError(f"FusionState needs {len(STATE.names)} values, got {len(self.values)}")
        if len(self.tare) != 4:
            raise ValueError("FusionState.tare must be a quaternion (w, x, y, z)")
        if not all(math.isfinite(v) for v in (*self.values, *self.tare)):
            raise ValueError("FusionState holds non-finite numbers")

    def to_dict(self) -> dict:
        """Plain dict of str, float and lists (json.dumps-able)."""
        return {
            "mode": self.mode,
            "tare": [float(v) for v in self.tare],
            "filter": {name: float(v) for name, v in zip(STATE.names, self.values)},
        }

    @classmethod
    def from_dict(cls, d: dict) -> FusionState:
        """Inverse of to_dict; raises ValueError on a missing or unknown field."""
        try:
            filt = d["filter"]
            missing = [name for name in STATE.names if name not in filt]
            unknown = [name for name in filt if name not in STATE.names]
            if missing or unknown:
                raise ValueError(f"state fields missing {missing} / unknown {unknown}")
            w, x, y, z = (float(v) for v in d["tare"])
            return cls(str(d["mode"]), (w, x, y, z), tuple(float(filt[name]) for name in STATE.names))
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"not a FusionState dict: {exc}") from exc
