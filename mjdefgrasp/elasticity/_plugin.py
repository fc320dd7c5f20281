"""Finds and registers the compiled co-rotational MuJoCo plugin (lazily, idempotently)."""

from __future__ import annotations

import ctypes
import functools
import threading
import warnings
from pathlib import Path

import mujoco

from mjdefgrasp.errors import InputError

PLUGIN_NAME = "mjdefgrasp.corotational"
LIBRARY_NAME = "libmjdefgrasp_corotational.so"
_PACKAGE_DIR = Path(__file__).resolve().parent
_lock = threading.Lock()


class PluginMissingError(InputError):
  """The co-rotational model was requested but the compiled plugin is unavailable."""


def library_path() -> Path:
  """Where the library lives: next to this module (wheel install or in-place build)."""
  return _PACKAGE_DIR / LIBRARY_NAME


@functools.cache
def _load() -> ctypes.CDLL:
  path = library_path()
  if not path.is_file():
    raise PluginMissingError(
        f"the co-rotational plugin {path.name} is not built; run `pip install .` or"
        " `python -m mjdefgrasp.elasticity.build_plugin` in the checkout"
    )
  with _lock:
    # dlopen of a loaded path returns the same handle, so the registering constructor runs once.
    lib = ctypes.CDLL(str(path))
    header = lib.mjdefgrasp_corotational_header_version()
    if header != mujoco.mj_version():
      raise PluginMissingError(
          f"{path.name} was built against MuJoCo {header} but MuJoCo {mujoco.mj_version()} is"
          " running; rebuild the package"
      )
  return lib


def is_available() -> bool:
  """True if the library exists and registers against the running MuJoCo."""
  try:
    ensure_registered()
  except PluginMissingError:
    return False
  return True


def ensure_registered() -> None:
  """Registers `mjdefgrasp.corotational` with MuJoCo; a no-op after the first call."""
  _load()


def register_if_built() -> bool:
  """Registers the plugin if the library is present; never raises (for package import).

  A missing library is normal in an unbuilt checkout and stays silent; a library that exists
  but cannot be used is reported as a warning here and as an error when the model is requested.
  """
  if not library_path().is_file():
    return False
  try:
    ensure_registered()
  except (PluginMissingError, OSError) as error:
    warnings.warn(f"mjdefgrasp.corotational plugin not registered: {error}", RuntimeWarning, stacklevel=2)
    return False
  return True
