"""Named study configurations (TOML files beside this module): ``mjdefgrasp study --preset NAME``."""

from __future__ import annotations

import pathlib

from mjdefgrasp.errors import InputError

_HERE = pathlib.Path(__file__).resolve().parent


def names() -> tuple[str, ...]:
  return tuple(sorted(p.stem for p in _HERE.glob("*.toml")))


def preset_path(name: str) -> pathlib.Path:
  path = _HERE / f"{name}.toml"
  if not path.is_file():
    raise InputError(f"unknown preset {name!r}; available: {', '.join(names())}")
  return path
