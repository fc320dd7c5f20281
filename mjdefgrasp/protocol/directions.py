"""The 16 test directions (PROTOCOL.md): regular points on the unit sphere, world frame.

Polar angles 30°, 90°, 150° from the world vertical; azimuths every 90° at 30° and 150° (4 each)
and every 45° at 90° (8); ordered 30° first, then 90°, then 150°, azimuth ascending from 0. Every
direction's antipode is in the set.
"""

from __future__ import annotations

import numpy as np

_RINGS = ((30.0, 90.0), (90.0, 45.0), (150.0, 90.0))  # (polar angle, azimuth step) [deg]


def test_directions() -> np.ndarray:
  """Unit vectors (sinθ cosφ, sinθ sinφ, cosθ), shape (16, 3)."""
  vectors = []
  for polar, step in _RINGS:
    theta = np.radians(polar)
    for azimuth in np.arange(0.0, 360.0, step):
      phi = np.radians(azimuth)
      vectors.append((np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)))
  return np.asarray(vectors)


DIRECTIONS = test_directions()
NUM_DIRECTIONS = len(DIRECTIONS)
