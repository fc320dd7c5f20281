"""Reading ``mjdefgrasp eval`` results directories (layout: mjdefgrasp.dataset.schema)."""

from __future__ import annotations

import dataclasses
import json
import pathlib
import re
from typing import Sequence

import h5py
import numpy as np
import pandas as pd

from mjdefgrasp.dataset import schema
from mjdefgrasp.dataset.store import unit_name
from mjdefgrasp.errors import InputError

TABLE_FILE = "results.parquet"
RUN_FILE = "run.json"
ARRAYS_DIR = "arrays"
SOURCE_COLUMN = "results_dir"  # added on load: which directory a row came from

CONTINUOUS_METRICS = tuple(m for m in schema.METRIC_COLUMNS if m != "pickup_success")

# Largest relative difference between an array file name's (rounded) modulus and the table's E.
_YOUNG_NAME_RTOL = 0.3
_ARRAY_NAME = re.compile(r"^(?P<object>.+)_E(?P<young>[-+0-9.eE]+)\.h5$")


def array_file_name(object_name: str, young: float) -> str:
  """arrays/<object>_E<E>.h5 as the eval names it (mjdefgrasp.dataset.store.unit_name)."""
  return f"{unit_name(object_name, young)}.h5"


@dataclasses.dataclass(frozen=True, kw_only=True)
class ResultsDir:
  """One results directory.

  path: the directory; table: its results.parquet; run: its run.json (empty if absent).
  """

  path: pathlib.Path
  table: pd.DataFrame
  run: dict

  def array_file(self, object_name: str, young: float) -> pathlib.Path | None:
    """The HDF5 file of (object, E), or None. The name's modulus may be rounded (older evals wrote
    E in %.0e), so the file with the nearest modulus within _YOUNG_NAME_RTOL is taken."""
    folder = self.path / ARRAYS_DIR
    if not folder.is_dir():
      return None
    best, best_error = None, np.inf
    for file in sorted(folder.glob("*.h5")):
      match = _ARRAY_NAME.match(file.name)
      if match is None or match["object"] != object_name:
        continue
      try:
        value = float(match["young"])
      except ValueError:
        continue
      error = abs(value - young) / young
      if error < best_error:
        best, best_error = file, error
    return best if best_error <= _YOUNG_NAME_RTOL else None

  def read_arrays(self, object_name: str, young: float, names: Sequence[str], grasp_ids: Sequence[int]) -> dict[str, np.ndarray]:
    """The named datasets of the given grasps (first axis); a missing dataset is left out.

    Rows are found through the file's `grasp_id` dataset when it has one, else grasp_id = row.
    """
    file = self.array_file(object_name, young)
    if file is None:
      return {}
    out = {}
    wanted = np.asarray(grasp_ids, dtype=np.int64)
    with h5py.File(file, "r") as h5:
      if "grasp_id" in h5:
        stored = np.asarray(h5["grasp_id"][:], dtype=np.int64)
        lookup = {int(g): i for i, g in enumerate(stored)}
        missing = [int(g) for g in wanted if int(g) not in lookup]
        if missing:
          raise InputError(f"{file}: no arrays for grasp {missing[0]}")
        index = np.array([lookup[int(g)] for g in wanted], dtype=np.int64)
      else:
        index = wanted
      for name in names:
        if name not in h5:
          continue
        dataset = h5[name]
        if index.size and (index.min() < 0 or index.max() >= dataset.shape[0]):
          raise InputError(f"{file}: dataset {name} has {dataset.shape[0]} grasps, row {int(index.max())} requested")
        # h5py fancy indexing needs increasing, unique indices.
        unique, inverse = np.unique(index, return_inverse=True)
        values = dataset[unique.tolist()] if index.size else dataset[:0]
        out[name] = np.asarray(values)[inverse]
    return out


def load_results_dir(path: str | pathlib.Path) -> ResultsDir:
  path = pathlib.Path(path)
  table_path = path / TABLE_FILE
  if not table_path.is_file():
    raise InputError(f"{path}: not a results directory (no {TABLE_FILE})")
  try:
    table = pd.read_parquet(table_path)
  except (OSError, ValueError) as exc:
    raise InputError(f"{table_path}: unreadable Parquet table ({exc})") from exc
  missing = [c for c in schema.TABLE_COLUMNS if c not in table.columns]
  if missing:
    raise InputError(f"{table_path}: missing columns {', '.join(missing)}")
  run: dict = {}
  run_path = path / RUN_FILE
  if run_path.is_file():
    try:
      run = json.loads(run_path.read_text())
    except json.JSONDecodeError as exc:
      raise InputError(f"{run_path}: not valid JSON ({exc.msg}, line {exc.lineno})") from exc
  return ResultsDir(path=path, table=table, run=run)


@dataclasses.dataclass(frozen=True, kw_only=True)
class Results:
  """Several results directories; ``table`` is their rows stacked, with column results_dir."""

  dirs: tuple[ResultsDir, ...]
  table: pd.DataFrame

  def dir_of(self, row_label) -> ResultsDir:
    return self.dirs[int(self.table.loc[row_label, SOURCE_COLUMN])]


def check_distinct(paths: Sequence[str | pathlib.Path]) -> None:
  """Raises InputError if two of `paths` are one folder (also through "..", "." or a link):
  its rows would be pooled twice, doubling their weight in the analysis."""
  given: dict[pathlib.Path, str | pathlib.Path] = {}
  for path in paths:
    folder = pathlib.Path(path).resolve()
    if folder in given:
      named = path if str(given[folder]) == str(path) else f"{given[folder]} and {path}"
      raise InputError(f"{named}: the same results directory given twice; give each once")
    given[folder] = path


def load_results(paths: Sequence[str | pathlib.Path]) -> Results:
  """Loads and stacks results directories. Raises InputError for a bad or empty one, or for one
  given twice."""
  if not paths:
    raise InputError("no results directory given")
  check_distinct(paths)
  dirs = tuple(load_results_dir(p) for p in paths)
  frames = []
  for i, d in enumerate(dirs):
    frame = d.table.copy()
    frame[SOURCE_COLUMN] = i
    frames.append(frame)
  table = pd.concat(frames, ignore_index=True)
  if table.empty:
    raise InputError(f"{', '.join(str(p) for p in paths)}: the results table has no rows")
  return Results(dirs=dirs, table=table)
