"""The published orientation: computed once per update, read by every request.

``OrientationState.render`` turns the estimator's output into the JSON document that
``GET /orientation`` returns, as bytes, so a request only hands over a reference.
Its model, for the OpenAPI document and the tests, is service.api.models.OrientationModel.

Document (all angles in degrees, quaternion scalar first, sensor-to-earth):

    {"t": 12.345,                       # s, the source's clock, of the last sample
     "quaternion": {"w": .., "x": .., "y": .., "z": ..},
     "euler_deg": {"roll": .., "pitch": .., "yaw": ..,
                   "convention": "ZYX intrinsic (yaw, pitch, roll)"},
     "frame": "ENU", "mode": "marg", "absolute": "...",   # reference frame; what is absolute
     "source": "sim", "samples": 2469, "rate_hz": 200.0,
     "diagnostics": {"gyro_bias_rad_s": [..], "gyro_bias_sigma_rad_s": [..],
                     "rest": false, "mag_disturbed": false, "acc_rejected": false}}
"""

from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np

from imutrack.orientation import quaternion as quat
from imutrack.orientation.fusion import Diagnostics

__all__ = ["EULER_CONVENTION", "OrientationState"]

EULER_CONVENTION = "ZYX intrinsic (yaw, pitch, roll)"


@dataclass(frozen=True, slots=True)
class OrientationState:
    """One published estimate and the bytes of its JSON document."""

    t: float
    q: tuple[float, float, float, float]
    samples: int
    json_bytes: bytes

    @classmethod
    def render(
        cls,
        t: float,
        q: tuple[float, float, float, float],
        *,
        mode: str,
        frame: str,
        absolute: str,
        source: str,
        samples: int,
        rate_hz: float | None,
        diagnostics: Diagnostics,
    ) -> OrientationState:
        """Build the document of one estimate; ``diagnostics`` as FusionFilter.diagnostics() gives them."""
        w, x, y, z = q
        yaw, pitch, roll = np.degrees(quat.to_euler_zyx(q)).tolist()
        document = {
            "t": t,
            "quaternion": {"w": w, "x": x, "y": y, "z": z},
            "euler_deg": {"roll": roll, "pitch": pitch, "yaw": yaw, "convention": EULER_CONVENTION},
            "frame": frame,
            "mode": mode,
            "absolute": absolute,
            "source": source,
            "samples": samples,
            "rate_hz": None if rate_hz is None else round(rate_hz, 3),
            "diagnostics": {
                "gyro_bias_rad_s": list(diagnostics["bias"]),
                "gyro_bias_sigma_rad_s": list(diagnostics["bias_sigma"]),
                "rest": diagnostics["rest"],
                "mag_disturbed": diagnostics["mag_disturbed"],
                "acc_rejected": diagnostics["acc_rejected"],
            },
        }
        return cls(t, q, samples, json.dumps(document, allow_nan=False).encode())
