"""Where the package's data folders live, for a source checkout and for an installed wheel."""

from __future__ import annotations

from pathlib import Path

_PACKAGE = Path(__file__).resolve().parent


def _data_dir(name: str) -> Path:
  # A wheel installs models/ and xml_templates/ inside the package (CMakeLists.txt); a checkout
  # keeps them at the repository root, one level up.
  for candidate in (_PACKAGE / name, _PACKAGE.parent / name):
    if candidate.is_dir():
      return candidate
  raise FileNotFoundError(f"mjdefgrasp data folder {name!r} not found next to {_PACKAGE}")


def models_dir() -> Path:
  return _data_dir("models")


def templates_dir() -> Path:
  return _data_dir("xml_templates")
