"""Writing results: one file per finished grasp (atomic), assembled into Parquet, HDF5 and run.json.

A killed run loses nothing already finished: each grasp's record lands in ``partial/`` through a
temporary file and a rename, and a re-run with the same configuration skips the grasps found
there. ``finalize`` then writes the user-facing files, again each through a rename. A killed
writer's temporary is removed when its path is written again on resume.
"""

from __future__ import annotations

import json
import os
import pathlib

import numpy as np
import pandas as pd

from mjdefgrasp._files import atomic_write
from mjdefgrasp.dataset.schema import TABLE_COLUMNS
from mjdefgrasp.errors import InputError


def number_text(value: float) -> str:
  """A modulus or density as the reference names it on its command line: 2e5, 1000, 0.3."""
  value = float(value)
  if value != 0 and (abs(value) >= 1e4 or abs(value) < 1e-3):
    mantissa, exponent = np.format_float_scientific(value, trim="-", exp_digits=1).split("e")
    return f"{mantissa}e{int(exponent)}"
  return np.format_float_positional(value, trim="-")


def unit_name(object_name: str, young: float) -> str:
  """<object>_E<E> with E exact in the reference's style (2e5, 2.4e5): distinct moduli never share
  a name (`%.0e` made 2e5 and 2.4e5 both "2e05"; analysis still reads such older names)."""
  return f"{object_name}_E{number_text(young)}"


_TEXT_COLUMNS = frozenset({"object", "material", "status", "failure_reason"})
_INT_COLUMNS = frozenset({"grasp_id", "solver_warnings"})


class ResultStore:
  """The output directory of one evaluation."""

  def __init__(self, root: str | pathlib.Path, *, config_hash: str):
    self.root = pathlib.Path(root)
    self.partial = self.root / "partial"
    try:
      self.partial.mkdir(parents=True, exist_ok=True)
      probe = self.partial / f".write-test-{os.getpid()}"
      probe.write_bytes(b"ok")
      probe.unlink()
    except OSError as exc:
      raise InputError(f"{self.root}: output directory is not writable ({exc.strerror})") from None
    marker = self.root / "config.hash"
    if marker.exists() and marker.read_text().strip() != config_hash:
      raise InputError(
        f"{self.root} holds results of a different configuration; choose another --out or delete it"
      )
    atomic_write(marker, lambda p: p.write_text(config_hash + "\n"))

  def _grasp_file(self, unit: str, grasp_id: int) -> pathlib.Path:
    return self.partial / unit / f"grasp_{grasp_id:05d}.npz"

  def finished(self, unit: str) -> set[int]:
    folder = self.partial / unit
    if not folder.is_dir():
      return set()
    return {int(p.stem.split("_")[1]) for p in folder.glob("grasp_*.npz")}

  def save_grasp(self, unit: str, grasp_id: int, row: dict, arrays: dict[str, np.ndarray]) -> None:
    path = self._grasp_file(unit, grasp_id)
    path.parent.mkdir(parents=True, exist_ok=True)

    def write(p):
      with open(p, "wb") as f:  # a file object, so that savez adds no ".npz" to the temporary's name
        np.savez(f, __row__=np.array(json.dumps(row, default=_json_default)), **arrays)

    atomic_write(path, write)

  def load_unit(self, unit: str) -> tuple[list[dict], list[dict[str, np.ndarray]]]:
    rows, arrays = [], []
    for path in sorted((self.partial / unit).glob("grasp_*.npz")):
      with np.load(path) as data:
        rows.append(json.loads(str(data["__row__"])))
        arrays.append({k: data[k] for k in data.files if k != "__row__"})
    return rows, arrays

  def finalize(self, units: list[str], *, run_info: dict, array_shapes: dict[str, tuple]) -> pd.DataFrame:
    """Writes results.parquet (all units), arrays/<unit>.h5 and run.json; returns the table."""
    tables = []
    (self.root / "arrays").mkdir(exist_ok=True)
    for unit in units:
      rows, arrays = self.load_unit(unit)
      if not rows:
        continue
      tables.append(pd.DataFrame(rows))
      _write_h5(self.root / "arrays" / f"{unit}.h5", rows, arrays, array_shapes)
    table = pd.concat(tables, ignore_index=True) if tables else pd.DataFrame(columns=list(TABLE_COLUMNS))
    for column in TABLE_COLUMNS:
      if column not in table:
        table[column] = np.nan
      if column in _TEXT_COLUMNS:
        table[column] = table[column].fillna("").astype(str)
      elif column in _INT_COLUMNS:
        table[column] = table[column].astype(np.int64)
      else:
        table[column] = pd.to_numeric(table[column], errors="coerce").astype(np.float64)
    table = table[list(TABLE_COLUMNS)].sort_values(["object", "young", "grasp_id"], kind="stable").reset_index(drop=True)
    atomic_write(self.root / "results.parquet", lambda p: table.to_parquet(p, index=False))
    atomic_write(self.root / "run.json", lambda p: p.write_text(json.dumps(run_info, indent=2, default=_json_default)))
    return table


def _write_h5(path: pathlib.Path, rows: list[dict], arrays: list[dict[str, np.ndarray]], shapes: dict) -> None:
  import h5py

  order = np.argsort([r["grasp_id"] for r in rows])
  count = len(rows)

  def stack(name: str):
    present = [arrays[i].get(name) for i in order]
    template = next((a for a in present if a is not None), None)
    if template is None:
      return None
    out = np.full((count, *np.shape(template)), np.nan)
    for k, value in enumerate(present):
      if value is not None:
        out[k] = value
    return out

  def write(p):
    with h5py.File(p, "w") as f:
      first = rows[order[0]]
      for key in ("object", "material", "young", "poisson", "density", "friction"):
        f.attrs[key] = first[key]
      f.create_dataset("grasp_id", data=np.array([rows[i]["grasp_id"] for i in order]))
      f.create_dataset("poses", data=np.array([[rows[i][c] for c in ("px", "py", "pz", "qw", "qx", "qy", "qz")] for i in order]))
      f.create_dataset("pickup_success", data=np.array([rows[i]["pickup_success"] for i in order], dtype=float))
      for name in shapes:
        if name == "pickup_success":
          continue
        data = stack(name)
        if data is not None:
          f.create_dataset(name, data=data, compression="gzip", compression_opts=4)

  atomic_write(path, write)


def _json_default(value):
  if isinstance(value, np.generic):
    return value.item()
  if isinstance(value, np.ndarray):
    return value.tolist()
  if hasattr(value, "value"):
    return value.value
  raise TypeError(f"cannot serialise {type(value).__name__}")
