"""The 16 test directions of PROTOCOL.md (world frame, polar axis = world vertical).

Lives here because ``mjdefgrasp.protocol.directions`` did not exist when the analysis stage was
written; import from there once it does (``protocol_directions`` below prefers it).
"""

from __future__ import annotations

import importlib

import numpy as np

# (polar angle [deg], number of azimuths) rows, in the protocol's order.
_RINGS = ((30.0, 4), (90.0, 8), (150.0, 4))

NUM_DIRECTIONS = sum(count for _, count in _RINGS)


def unit_directions() -> np.ndarray:
  """Unit vectors, shape (16, 3): polar 30° (4 azimuths), 90° (8), 150° (4), azimuth ascending from 0."""
  rows = []
  for polar_deg, count in _RINGS:
    theta = np.deg2rad(polar_deg)
    for k in range(count):
      phi = 2.0 * np.pi * k / count
      rows.append((np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)))
  return np.array(rows)


def protocol_directions() -> np.ndarray:
  """The protocol module's directions where it exists, else ours (the same set)."""
  try:
    module = importlib.import_module("mjdefgrasp.protocol.directions")
  except ImportError:
    return unit_directions()
  for name in ("unit_directions", "test_directions", "directions", "DIRECTIONS"):
    value = getattr(module, name, None)
    if value is not None:
      return np.asarray(value() if callable(value) else value, dtype=float).reshape(-1, 3)
  return unit_directions()
