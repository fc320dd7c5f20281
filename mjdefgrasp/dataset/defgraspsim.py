"""DefGraspSim-compatible result files: export of our units, import of theirs.

The reference implementation (NVlabs/DefGraspSim) writes one HDF5 per (object, density, E,
Poisson ratio, test) at ``<results>/<object>/<E>/<object>_<density>_<E>_<poisson>_<mode>_tag<tag>_results.h5``
and creates every dataset of PROTOCOL.md in each of them (first axis = grasp), filling only what
that test measured. We write the same names and shapes, so its analysis scripts (which list the
modulus folders and pick files by mode name) read ours, with two deliberate differences:

* values a test did not produce are NaN, not 0 (a stored 0 cannot be told from "never ran");
* a group ``mjdefgrasp/`` holds our full results table for those grasps, so importing our own
  export is lossless. The reference scripts only index datasets by name and never see it.

Importing a genuine reference file derives what its arrays determine (pickup success, stress,
deformation, strain energy, the four distance features, the instabilities, deformation
controllability); columns it cannot know (pose, status detail, timing) stay NaN or empty.
"""

from __future__ import annotations

import pathlib
import re

import numpy as np
import pandas as pd

from mjdefgrasp._files import atomic_write
from mjdefgrasp.dataset import schema
from mjdefgrasp.dataset.store import number_text
from mjdefgrasp.errors import InputError
from mjdefgrasp.material import Material

NUM_DIRECTIONS = 16  # D: the regular directions of PROTOCOL.md
REORIENT_STATES = 4  # orientations recorded per direction (π/4, π/2, 3π/4, π)

# Our test name -> the reference code's mode name (its file names and result-skip logic).
MODES = {"pickup": "pickup", "reorient": "reorient", "linear": "lin_acc", "angular": "ang_acc"}

# Datasets only the named mode fills; every other reference dataset comes from the squeeze and
# pickup that each mode runs first, so it is written into every mode's file.
MODE_ONLY = {
  "reorient": ("reorientation_meshes", "reorientation_stresses"),
  "lin_acc": ("lin_acc_fail_accs",),
  "ang_acc": ("ang_acc_fail_accs",),
}
_DYNAMIC_SHARED = ("directions", "timed_out")  # filled by whichever dynamic mode the file is for

TABLE_GROUP = "mjdefgrasp"
TEXT_COLUMNS = ("object", "material", "status", "failure_reason")
INT_COLUMNS = ("grasp_id", "solver_warnings")

_FILE_PATTERN = re.compile(
  r"^(?P<object>.+)_(?P<density>[^_]+)_(?P<young>[^_]+)_(?P<poisson>[^_]+)_"
  r"(?P<mode>pickup|reorient|lin_acc|ang_acc|shake|twist)_tag(?P<tag>.*)_results\.h5$"
)
# The reference code's older names for the two acceleration modes.
_MODE_ALIASES = {"shake": "lin_acc", "twist": "ang_acc"}
_MODE_DATASET_ALIASES = {"shake_fail_accs": "lin_acc_fail_accs", "twist_fail_accs": "ang_acc_fail_accs"}


def result_path(root: str | pathlib.Path, *, object_name: str, density: float, young: float, poisson: float, mode: str, tag: str = "") -> pathlib.Path:
  """Where the reference layout keeps one (object, E, test) file under `root`."""
  e = number_text(young)
  name = f"{object_name}_{number_text(density)}_{e}_{number_text(poisson)}_{mode}_tag{tag}_results.h5"
  return pathlib.Path(root) / object_name / e / name


def normalize_table(table: pd.DataFrame) -> pd.DataFrame:
  """schema.TABLE_COLUMNS in order with their dtypes; missing columns become NaN or ''."""
  table = table.copy()
  for column in schema.TABLE_COLUMNS:
    if column not in table:
      table[column] = np.nan
    if column in TEXT_COLUMNS:
      values = table[column].astype(object)
      table[column] = values.where(values.notna(), "").astype(str)
    elif column in INT_COLUMNS:
      table[column] = pd.to_numeric(table[column], errors="coerce").fillna(0).astype(np.int64)
    else:
      table[column] = pd.to_numeric(table[column], errors="coerce").astype(np.float64)
  table = table[list(schema.TABLE_COLUMNS)]
  return table.sort_values(["object", "young", "grasp_id"], kind="stable").reset_index(drop=True)


def _dims(arrays: dict[str, np.ndarray], *, nodes: int | None, elements: int | None) -> dict[str, int]:
  n = next((a.shape[1] for k, a in arrays.items() if k in ("pre_contact_positions", "positions_at_force", "positions_under_gravity")), nodes)
  t = next((a.shape[1] for k, a in arrays.items() if k in ("pre_contact_stresses", "stresses_at_force", "stresses_under_gravity")), elements)
  if n is None or t is None:
    raise InputError("cannot size the DefGraspSim arrays: no positions/stresses recorded and no mesh size given")
  return {"n": int(n), "T": int(t), "D": NUM_DIRECTIONS}


def _belongs(name: str, mode: str) -> bool:
  owner = next((m for m, names in MODE_ONLY.items() if name in names), None)
  if owner is not None:
    return owner == mode
  if name in _DYNAMIC_SHARED:
    return mode in MODE_ONLY
  return True


def write_unit(
  root: str | pathlib.Path,
  table: pd.DataFrame,
  arrays: dict[str, np.ndarray],
  *,
  tests: tuple[str, ...],
  nodes: int | None = None,
  elements: int | None = None,
  tag: str = "",
) -> list[pathlib.Path]:
  """Writes one reference-layout file per test for one (object, E) and returns their paths.

  Args:
    root: the reference "results/" folder.
    table: that unit's rows (one per grasp, schema.TABLE_COLUMNS).
    arrays: reference-named arrays with first axis ordered like ``table.grasp_id`` ascending.
    tests: our test names (MODES keys).
    nodes, elements: mesh size, for units where no grasp recorded positions or stresses.
  """
  import h5py

  table = normalize_table(table)
  if table.empty:
    raise InputError("cannot export a unit without rows")
  if table.object.nunique() != 1 or table.young.nunique() != 1:
    raise InputError("a DefGraspSim file holds one object and one modulus")
  count = len(table)
  for name, value in arrays.items():
    if np.shape(value)[0] != count:
      raise InputError(f"array {name!r} has {np.shape(value)[0]} grasps, the table {count}")
  dims = _dims(arrays, nodes=nodes, elements=elements)
  first = table.iloc[0]
  written = []
  for test in tests:
    try:
      mode = MODES[test]
    except KeyError:
      raise InputError(f"no DefGraspSim mode for test {test!r}; known: {', '.join(MODES)}") from None
    path = result_path(
      root, object_name=first.object, density=first.density, young=first.young, poisson=first.poisson, mode=mode, tag=tag
    )
    path.parent.mkdir(parents=True, exist_ok=True)

    def write(p, mode=mode):
      with h5py.File(p, "w") as f:
        for key in ("object", "material", "young", "poisson", "density", "friction"):
          f.attrs[key] = first[key]
        f.attrs["mode"] = mode
        f.create_dataset("grasp_index", data=table.grasp_id.to_numpy(np.float64))
        for name, symbolic in schema.ARRAY_SHAPES.items():
          shape = (count, *(dims[s] if isinstance(s, str) else s for s in symbolic[1:]))
          data = np.asarray(arrays[name], dtype=np.float64) if name in arrays and _belongs(name, mode) else None
          if name == "pickup_success" and data is None:
            data = table.pickup_success.to_numpy(np.float64)
          if data is None:
            data = np.full(shape, np.nan)
          if data.shape != shape:
            raise InputError(f"array {name!r} has shape {data.shape}, the reference layout needs {shape}")
          f.create_dataset(name, data=data, compression="gzip" if data.ndim > 1 else None)
        group = f.create_group(TABLE_GROUP)
        for column in schema.TABLE_COLUMNS:
          values = table[column].to_numpy()
          if column in TEXT_COLUMNS:
            group.create_dataset(column, data=values.astype(object), dtype=h5py.string_dtype())
          else:
            group.create_dataset(column, data=values)

    atomic_write(path, write)
    written.append(path)
  return written


def read_arrays(path: str | pathlib.Path) -> dict[str, np.ndarray]:
  """The reference-named arrays of an ``evaluate`` unit file (arrays/<object>_E<E>.h5)."""
  import h5py

  with h5py.File(path, "r") as f:
    return {name: f[name][()] for name in schema.ARRAY_SHAPES if name in f}


# -- import ---------------------------------------------------------------------------------


def find_result_files(directory: str | pathlib.Path) -> list[pathlib.Path]:
  directory = pathlib.Path(directory)
  if not directory.is_dir():
    raise InputError(f"{directory}: not a directory")
  files = sorted(p for p in directory.rglob("*_results.h5") if _FILE_PATTERN.match(p.name))
  if not files:
    raise InputError(f"{directory}: no DefGraspSim result files (<object>_<density>_<E>_<poisson>_<mode>_tag<tag>_results.h5)")
  return files


def import_results(directory: str | pathlib.Path, *, friction: float = np.nan) -> pd.DataFrame:
  """All result files under `directory` as our table, one row per (object, E, grasp).

  Files we exported carry their table and are read back exactly; reference files are derived
  from their arrays, merging the modes of one (object, E) by grasp index. A grasp whose
  pre-contact mesh is all zeros was never run (the reference's own test) and is left out.
  friction: the μ the reference run used (its files do not record it).
  """
  ours: dict[tuple, pd.DataFrame] = {}
  derived: dict[tuple, dict[int, dict]] = {}
  for path in find_result_files(directory):
    key, table = _read_file(path, friction=friction)
    if isinstance(table, pd.DataFrame):
      ours.setdefault(key, table)
    else:
      rows = derived.setdefault(key, {})
      for grasp_id, row in table.items():
        merged = rows.setdefault(grasp_id, {})
        for column, value in row.items():
          if column not in merged or _missing(merged[column]):
            merged[column] = value
  frames = list(ours.values())
  for key, rows in derived.items():
    if key in ours:
      continue  # our own export of the same unit is authoritative
    if rows:  # a file of never-run grasps (all-zero meshes) adds no rows
      frames.append(pd.DataFrame(list(rows.values())))
  if not frames:
    raise InputError(f"{directory}: the result files hold no finished grasp")
  return normalize_table(pd.concat(frames, ignore_index=True))


def _missing(value) -> bool:
  return value is None or (isinstance(value, float) and np.isnan(value))


def _read_file(path: pathlib.Path, *, friction: float):
  import h5py

  match = _FILE_PATTERN.match(path.name)
  mode = _MODE_ALIASES.get(match["mode"], match["mode"])
  try:
    young, density, poisson = float(match["young"]), float(match["density"]), float(match["poisson"])
  except ValueError:
    raise InputError(f"{path}: cannot read density, E and Poisson ratio from the file name") from None
  try:
    Material(young=young, density=density, poisson=poisson)  # the package's own material checks
  except InputError as exc:
    raise InputError(f"{path}: the file name gives E = {young:g} Pa, density {density:g} kg/m^3, Poisson ratio "
                     f"{poisson:g} ({exc})") from None
  object_name = match["object"]
  try:
    f = h5py.File(path, "r")
  except OSError as exc:
    raise InputError(f"{path}: not a readable HDF5 file ({exc})") from None
  with f:
    key = (object_name, young)
    if TABLE_GROUP in f:
      group = f[TABLE_GROUP]
      table = pd.DataFrame({c: group[c].asstr()[()] if c in TEXT_COLUMNS else group[c][()] for c in group})
      return key, normalize_table(table)
    data = {_MODE_DATASET_ALIASES.get(k, k): f[k][()] for k in f if isinstance(f[k], h5py.Dataset)}
  try:
    rows = _derive_rows(data, mode=mode, object_name=object_name, young=young, density=density, poisson=poisson,
                        friction=friction)
  except KeyError as exc:
    raise InputError(f"{path}: no dataset {exc.args[0]!r}, which a DefGraspSim {mode} file has") from None
  except (IndexError, ValueError, TypeError) as exc:
    raise InputError(f"{path}: datasets of another shape than a DefGraspSim {mode} file's ({exc})") from None
  return key, rows


def _derive_rows(data: dict, *, mode: str, object_name: str, young: float, density: float, poisson: float, friction: float) -> dict[int, dict]:
  from mjdefgrasp.metrics.deformation import max_deformation

  if "pre_contact_positions" not in data:
    raise InputError(f"{object_name} E={young:g} ({mode}): the file has no pre_contact_positions dataset")
  count = data["pre_contact_positions"].shape[0]
  grasp_index = data.get("grasp_index")
  rows = {}
  for i in range(count):
    pre = data["pre_contact_positions"][i]
    if not np.any(pre):
      continue
    grasp_id = int(grasp_index[i]) if grasp_index is not None and np.any(grasp_index) else i
    row = {
      "object": object_name, "material": "corotational", "young": young, "poisson": poisson,
      "density": density, "friction": friction, "grasp_id": grasp_id,
    }
    if mode == "pickup":
      success = float(data["pickup_success"][i])
      row["pickup_success"] = success
      row["status"] = "ok" if success else "dropped"
      if success:
        row["stress_max"] = float(np.max(data["stresses_under_gravity"][i]))
        row["strain_energy"] = float(data["se_under_gravity"][i])
        row["deformation_max"] = float(max_deformation(pre, data["positions_under_gravity"][i]))
      for column, name in (("pure_dist", "pure_distances"), ("perp_dist", "perp_distances"), ("edge_dist", "edge_distances"), ("num_contacts", "num_gripper_contacts")):
        if name in data:
          row[column] = float(np.mean(data[name][i]))
    elif mode == "lin_acc":
      row["linear_instability"] = float(np.mean(data["lin_acc_fail_accs"][i]))
    elif mode == "ang_acc":
      row["angular_instability"] = float(np.mean(data["ang_acc_fail_accs"][i]))
    elif mode == "reorient":
      meshes = data["reorientation_meshes"][i].reshape(-1, *pre.shape)
      row["deformation_controllability"] = float(np.max(max_deformation(pre, meshes)))
    rows[grasp_id] = row
  return rows


