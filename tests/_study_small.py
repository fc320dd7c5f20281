"""The small study of the resume and Ray tests: two primitives × two moduli × one grasp, pickup
with a short protocol (a centred top-down grasp, so each unit simulates a real squeeze and lift)."""

from __future__ import annotations

import os
import pathlib

import h5py
import numpy as np
import pandas as pd

import mjdefgrasp
from mjdefgrasp.dataset import study

# Child processes must import the package this test process imported (the installed one in CI),
# not a source checkout that would shadow it from the working directory or PYTHONPATH.
PACKAGE_ROOT = pathlib.Path(mjdefgrasp.__file__).resolve().parents[1]


def child_pythonpath() -> str:
  """PYTHONPATH for a child process: this package first, then whatever was set."""
  return os.pathsep.join([str(PACKAGE_ROOT), os.environ.get("PYTHONPATH", "")])

# Top-down across the object's y side, pads a few mm above its middle (as in test_pickup.py).
CENTRED = np.r_[0.0, 0.0, 0.106, 0.0, 0.70710678, 0.70710678, 0.0]

STUDY = """
objects = ["prism", "cone"]
moduli = [2e5, 2e6]
grasps = "grasps.npy"
tests = ["pickup"]
out = "{out}"

[protocol]
settle.time = 0.05
squeeze.closing_speed = 0.2
squeeze.force_ramp_time = 0.05
squeeze.settle_window = 0.02
pickup.platform_speed = 0.1
pickup.platform_drop = 0.01
pickup.hold_time = 0.05
"""

UNITS = ("cone_E2e5", "cone_E2e6", "prism_E2e5", "prism_E2e6")
TIMING_COLUMNS = ["wall_time"]
BARRIER_TIMEOUT = 300.0  # [s] every spawned worker imports the whole stack first; a guard against a hang


def write_study(folder: pathlib.Path, out: str) -> pathlib.Path:
  folder.mkdir(parents=True, exist_ok=True)
  np.save(folder / "grasps.npy", CENTRED[None])
  path = folder / "study.toml"
  path.write_text(STUDY.format(out=out))
  return path


def dataset(root: pathlib.Path) -> tuple[pd.DataFrame, dict]:
  """The study's table (timing columns dropped) and every DefGraspSim array, by file."""
  table = study.read_table(root).drop(columns=TIMING_COLUMNS)
  arrays = {}
  for path in sorted((root / study.EXPORT_DIR).rglob("*.h5")):
    with h5py.File(path, "r") as f:
      arrays[str(path.relative_to(root))] = {k: f[k][()] for k in f if isinstance(f[k], h5py.Dataset)}
  return table, arrays


def assert_same_dataset(a: tuple[pd.DataFrame, dict], b: tuple[pd.DataFrame, dict]) -> None:
  pd.testing.assert_frame_equal(a[0], b[0])
  assert a[1].keys() == b[1].keys()
  for name in a[1]:
    assert a[1][name].keys() == b[1][name].keys(), name
    for key in a[1][name]:
      np.testing.assert_array_equal(a[1][name][key], b[1][name][key], err_msg=f"{name}:{key}")


def pinned_device(barrier) -> tuple[int, str | None]:
  """(pid, CUDA_VISIBLE_DEVICES) of the worker running this, once every worker holds a task."""
  import os

  barrier.wait(timeout=BARRIER_TIMEOUT)
  return os.getpid(), os.environ.get("CUDA_VISIBLE_DEVICES")
