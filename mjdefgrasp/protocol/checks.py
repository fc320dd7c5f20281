"""Range checks of protocol settings: a negative hold or an infinite timeout is refused where
the setting is made (a study file, an override), not found as odd results later."""

from __future__ import annotations

import math

from mjdefgrasp.errors import InputError


def _number(value) -> bool:
  return isinstance(value, (int, float)) and not isinstance(value, bool) and not math.isnan(value)


def require(obj, *, positive: tuple[str, ...] = (), non_negative: tuple[str, ...] = (),
            limits: tuple[str, ...] = ()) -> None:
  """Raises InputError unless each named field of obj is: positive, a finite number > 0 (a speed,
  a gain, a duration that bounds a phase); non_negative, a finite number >= 0; limits, a number
  > 0 that may be inf (a check switched off)."""
  for name in positive:
    value = getattr(obj, name)
    if not (_number(value) and math.isfinite(value) and value > 0):
      raise InputError(f"{name} must be a finite number > 0, got {value!r}")
  for name in non_negative:
    value = getattr(obj, name)
    if not (_number(value) and math.isfinite(value) and value >= 0):
      raise InputError(f"{name} must be a finite number >= 0, got {value!r}")
  for name in limits:
    value = getattr(obj, name)
    if not (_number(value) and value > 0):
      raise InputError(f"{name} must be a number > 0 (inf: no limit), got {value!r}")
