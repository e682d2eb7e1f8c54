"""Unit factors to imutrack's units (m/s^2, rad/s, uT), shared by the protocols."""

import math

__all__ = ["G", "DEG", "GAUSS"]

G = 9.80665  # m/s^2 per g (standard gravity)
DEG = math.pi / 180.0  # rad per degree
GAUSS = 100.0  # uT per gauss
