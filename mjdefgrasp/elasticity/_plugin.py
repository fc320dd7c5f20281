"""Finds and registers the compiled co-rotational MuJoCo plugin (lazily, idempotently)."""

from __future__ import annotations

import ctypes
import dataclasses
import functools
import sys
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
  """Where the library lives: next to this module (wheel install or in-place build).

  A source checkout on `sys.path` (`python -m` run from its root, a Ray worker started there)
  shadows the installed package without carrying the compiled library, so the installed copies
  of this package further down `sys.path` are searched next; the header-version check in
  `_load` still refuses a library built against another MuJoCo.
  """
  here = _PACKAGE_DIR / LIBRARY_NAME
  if here.is_file():
    return here
  relative = _PACKAGE_DIR.relative_to(_PACKAGE_DIR.parents[1])
  for entry in sys.path:
    candidate = Path(entry or ".").resolve() / relative / LIBRARY_NAME
    if candidate.is_file():
      return candidate
  return here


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


@dataclasses.dataclass(frozen=True, kw_only=True)
class PluginStats:
  """Counters of one plugin instance in one MjData (accumulated since the MjData was made).

  Attributes:
    calls: compute() calls (one per passive-force evaluation, i.e. one per mj_step).
    evaluations: element evaluations, calls × elements.
    fallbacks: element evaluations whose warm-started Newton polar rotation was rejected and
      the exact eigen-decomposition was used instead.
    newton_iterations: Newton steps taken over all element evaluations (rejected attempts
      included).
    seconds: wall time spent in compute() [s].
  """

  calls: int
  evaluations: int
  fallbacks: int
  newton_iterations: int
  seconds: float


def stats(data: mujoco.MjData, instance: int = 0) -> PluginStats:
  """The co-rotational plugin's counters for plugin instance `instance` of `data`."""
  if not 0 <= instance < len(data.plugin_data):
    raise InputError(f"plugin instance {instance} does not exist (the model has {len(data.plugin_data)})")
  fn = _load().mjdefgrasp_corotational_stats
  fn.restype = ctypes.c_int
  fn.argtypes = [ctypes.c_size_t] + [ctypes.POINTER(ctypes.c_longlong)] * 4 + [ctypes.POINTER(ctypes.c_double)]
  calls, evaluations, fallbacks, newton = (ctypes.c_longlong() for _ in range(4))
  seconds = ctypes.c_double()
  if fn(int(data.plugin_data[instance]), calls, evaluations, fallbacks, newton, seconds) != 0:
    raise InputError(f"plugin instance {instance} holds no co-rotational data")
  return PluginStats(
      calls=calls.value,
      evaluations=evaluations.value,
      fallbacks=fallbacks.value,
      newton_iterations=newton.value,
      seconds=seconds.value,
  )
