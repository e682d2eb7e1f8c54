"""GET /devices: the service's devices, in order (the first is the one the single-device endpoints mean).

Each device also has its own endpoints under ``/devices/{name}/``: ``orientation``, ``stream``,
``health``, ``calibration``, ``reset``, ``tare``, ``ws`` (create_app mounts the same routers there).
"""

from __future__ import annotations

from fastapi import APIRouter

from .deps import DevicesDep
from .models import DevicesModel

__all__ = ["router"]

router = APIRouter(tags=["devices"])


@router.get("/devices", response_model=DevicesModel)
async def devices(devices: DevicesDep) -> dict:
    """Per device: its name, source (kind and name), estimator mode, whether it is live, samples integrated
    and its last error; ``default``: the device of /orientation, /stream, /health, ... (null while a fleet
    has found none)."""
    return {"default": None if devices.first is None else devices.first.name, "devices": devices.summary()}
