"""Grasp files: DefGraspSim HDF5 (dataset `poses`), .npy and .csv of [px, py, pz, qw, qx, qy, qz] rows.

Every problem with a file is an InputError with a one-line message naming the file, which the CLI
prints before exiting with code 2.
"""

from __future__ import annotations

import enum
from pathlib import Path

import h5py
import numpy as np

from mjdefgrasp.errors import InputError
from mjdefgrasp.grasps.pose import POSE_COLUMNS, GraspSet

POSES_DATASET = "poses"
# Optional sampler metadata stored beside `poses` in HDF5 files (DefGraspSim ignores them).
CONTACT_POINTS_DATASET = "contact_points"
JAW_WIDTH_DATASET = "jaw_width"
# Digits written to .csv: float64 round-trips exactly with 17 significant digits.
_CSV_FORMAT = "%.17g"


class GraspFormat(enum.Enum):
  HDF5 = "hdf5"
  NPY = "npy"
  CSV = "csv"


_SUFFIXES: dict[str, GraspFormat] = {
    ".h5": GraspFormat.HDF5,
    ".hdf5": GraspFormat.HDF5,
    ".npy": GraspFormat.NPY,
    ".csv": GraspFormat.CSV,
}


def grasp_format(path: str | Path) -> GraspFormat:
  """The format a grasp file's extension names; InputError for any other extension."""
  suffix = Path(path).suffix.lower()
  try:
    return _SUFFIXES[suffix]
  except KeyError:
    known = ", ".join(_SUFFIXES)
    raise InputError(f"grasp file {str(path)!r} has unknown extension {suffix!r}; use one of {known}") from None


def _one_line(error: BaseException) -> str:
  return " ".join(str(error).split())


def load_grasps(path: str | Path) -> GraspSet:
  """Reads a grasp file (.h5/.hdf5 with dataset `poses`, .npy, or .csv) into a GraspSet.

  Rows must be finite [px, py, pz, qw, qx, qy, qz] in the mesh frame, at least one of them, with
  quaternion norms within 1e-3 of 1 (they are normalised). HDF5 files may also hold the sampler's
  `contact_points` (N, 2, 3) and `jaw_width` (N,).
  """
  path = Path(path)
  fmt = grasp_format(path)
  if not path.is_file():
    raise InputError(f"grasp file {str(path)!r} does not exist")
  extras: dict[str, np.ndarray] = {}
  if fmt is GraspFormat.HDF5:
    poses, extras = _read_hdf5(path)
  elif fmt is GraspFormat.NPY:
    poses = _read_npy(path)
  else:
    poses = _read_csv(path)
  try:
    return GraspSet(poses=poses, **extras)
  except InputError as error:
    raise InputError(f"grasp file {str(path)!r}: {error}") from None


def _read_hdf5(path: Path) -> tuple[np.ndarray, dict[str, np.ndarray]]:
  try:
    with h5py.File(path, "r") as f:
      if POSES_DATASET not in f or not isinstance(f[POSES_DATASET], h5py.Dataset):
        found = ", ".join(sorted(f.keys())) or "nothing"
        raise InputError(f"grasp file {str(path)!r} has no dataset {POSES_DATASET!r} (found: {found})")
      poses = _as_float(f[POSES_DATASET][()], path)
      extras = {}
      for name in (CONTACT_POINTS_DATASET, JAW_WIDTH_DATASET):
        if name in f and isinstance(f[name], h5py.Dataset):
          extras[name] = _as_float(f[name][()], path)
  except OSError as error:
    raise InputError(f"grasp file {str(path)!r} is not a readable HDF5 file: {_one_line(error)}") from None
  return poses, extras


def _read_npy(path: Path) -> np.ndarray:
  try:
    data = np.load(path, allow_pickle=False)
  except (OSError, ValueError, EOFError) as error:
    raise InputError(f"grasp file {str(path)!r} is not a readable .npy array: {_one_line(error)}") from None
  return _as_float(data, path)


def _as_float(data: np.ndarray, path: Path) -> np.ndarray:
  data = np.asarray(data)
  if data.dtype.kind not in "biuf":
    raise InputError(f"grasp file {str(path)!r} holds {data.dtype} values, not numbers")
  return data.astype(np.float64)


def _read_csv(path: Path) -> np.ndarray:
  try:
    text = path.read_text(encoding="utf-8")
  except (OSError, UnicodeDecodeError) as error:
    raise InputError(f"grasp file {str(path)!r} is not a readable text file: {_one_line(error)}") from None
  rows: list[list[float]] = []
  first = True
  for lineno, line in enumerate(text.splitlines(), start=1):
    line = line.strip()
    if not line or line.startswith("#"):
      continue
    fields = [field.strip() for field in line.split(",")]
    if first:
      first = False
      if not _all_numbers(fields):
        header = tuple(field.lower() for field in fields)
        if header != POSE_COLUMNS:
          raise InputError(f"grasp file {str(path)!r} line {lineno}: header must be "
                           f"{','.join(POSE_COLUMNS)}, got {line[:80]!r}")
        continue
    if len(fields) != len(POSE_COLUMNS):
      raise InputError(f"grasp file {str(path)!r} line {lineno}: expected {len(POSE_COLUMNS)} "
                       f"comma-separated values, got {len(fields)}")
    try:
      rows.append([float(field) for field in fields])
    except ValueError:
      raise InputError(f"grasp file {str(path)!r} line {lineno}: not a number in {line[:80]!r}") from None
  if not rows:
    raise InputError(f"grasp file {str(path)!r} holds no grasp rows")
  return np.array(rows, dtype=np.float64)


def _all_numbers(fields: list[str]) -> bool:
  try:
    for field in fields:
      float(field)
  except ValueError:
    return False
  return True


def save_grasps(grasps: GraspSet, path: str | Path) -> None:
  """Writes grasps in the format the extension names (HDF5: dataset `poses` plus any metadata)."""
  path = Path(path)
  fmt = grasp_format(path)
  try:
    path.parent.mkdir(parents=True, exist_ok=True)
    if fmt is GraspFormat.HDF5:
      with h5py.File(path, "w") as f:
        f.create_dataset(POSES_DATASET, data=grasps.poses)
        if grasps.contact_points is not None:
          f.create_dataset(CONTACT_POINTS_DATASET, data=grasps.contact_points)
        if grasps.jaw_width is not None:
          f.create_dataset(JAW_WIDTH_DATASET, data=grasps.jaw_width)
    elif fmt is GraspFormat.NPY:
      with path.open("wb") as f:
        np.save(f, grasps.poses, allow_pickle=False)
    else:
      np.savetxt(path, grasps.poses, delimiter=",", header=",".join(POSE_COLUMNS), comments="",
                 fmt=_CSV_FORMAT)
  except OSError as error:
    raise InputError(f"cannot write grasp file {str(path)!r}: {_one_line(error)}") from None

