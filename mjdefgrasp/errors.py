"""Errors that reach the user as one line and exit code 2 (the CLI catches them), and the
one-line notices that are not errors."""

from __future__ import annotations

import sys


class InputError(ValueError):
  """Bad user input: a mesh, a material, a grasp file or an option that cannot be used.

  The message is a complete sentence naming the problem; the CLI prints it alone and exits 2.
  """

  exit_code = 2


class SimulationError(RuntimeError):
  """A simulation that cannot continue (NaN, runaway, buffer overflow); grasps record it as status."""


def notice(text: str) -> None:
  """A one-line note to the user on stderr (a setting not used, a mesh simplified)."""
  print(f"notice: {text}", file=sys.stderr)
