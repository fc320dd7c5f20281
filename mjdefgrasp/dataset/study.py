"""Studies: many objects × moduli × tests, resumable, local or on a Ray cluster.

A study's work unit is one (object, E). Its root directory holds:

  study.json                      configuration, its hash, versions (written before any unit)
  units/<unit>/                   the unit's ``evaluate`` directory (per-grasp resume, scratch)
  table/object=<o>/young=<E>/part-0.parquet
                                  the unit's rows: one partitioned (hive) Parquet dataset
  defgraspsim/<o>/<E>/<o>_<ρ>_<E>_<ν>_<mode>_tag_results.h5
                                  per-grasp arrays in the DefGraspSim layout, one per test
  manifest/<unit>.json            the unit's manifest entry: written last, it marks it finished
  results.parquet                 every finished unit in one file (rewritten after each run)

Every file is written to a temporary name and renamed, so a killed study leaves either the old
file or the new one. A unit counts as finished only once its manifest entry exists and matches
the study's configuration; a re-run redoes every other unit under the same file names, so each
unit is in the dataset exactly once. Partition files without a manifest entry (a kill between
the two renames) are overwritten by the re-run and ignored by ``read_table``.

The partition values are typed by ``PARTITIONING`` (``object`` string, ``young`` float64); plain
``pandas.read_parquet(root / "table")`` reads them as categories.
"""

from __future__ import annotations

import dataclasses
import enum
import hashlib
import inspect
import json
import math
import os
import pathlib
import shutil
import socket
import sys
import tempfile
import time
import tomllib
import typing
import urllib.parse

import numpy as np
import pandas as pd

from mjdefgrasp._files import atomic_write
from mjdefgrasp.dataset import defgraspsim
from mjdefgrasp.dataset.store import unit_name
from mjdefgrasp.errors import InputError
from mjdefgrasp.material import Material
from mjdefgrasp.protocol import presets
from mjdefgrasp.protocol.config import ProtocolConfig
from mjdefgrasp.protocol.dynamic import DynamicConfig
from mjdefgrasp.scene.build import SceneConfig
from mjdefgrasp.scene.load import NODE_MASS_MODEL

TABLE_DIR = "table"
UNITS_DIR = "units"
MANIFEST_DIR = "manifest"
EXPORT_DIR = "defgraspsim"
STUDY_FILE = "study.json"
RESULTS_FILE = "results.parquet"
PART_FILE = "part-0.parquet"

# Cost model when the study has no measured grasp yet. Measured on this project's 2-core dev
# machine (MuJoCo C, one core per grasp, pickup only): prism 8.7 s wall for 1.235 s simulated,
# 1460 elements; spheroid 14.7 s / 1.172 s, 2739 elements -> 4.8e-3 and 4.6e-3.
DEFAULT_WALL_PER_SIM_SECOND_PER_ELEMENT = 4.7e-3  # [s wall / (s simulated · element)]
# Simulated time from grasp start to force convergence (close + squeeze), same measurements: 0.4-0.53 s.
SQUEEZE_SIM_SECONDS = 0.5  # [s]

BYTES_PER_VALUE = 8  # float64
DISK_SAFETY_FACTOR = 1.5  # on the estimated study size (compression is ignored, so this is generous)
DISK_MARGIN_BYTES = 64 * 2**20  # headroom for tables, manifests and temporary files [B]

# ray.init retries an address nobody answers at forever; a cluster's head answers a TCP connect
# at once, so a few seconds tell an unreachable one apart before anything is written.
RAY_CONNECT_TIMEOUT = 5.0  # [s]
RAY_CLIENT_PREFIX = "ray://"
RAY_CLIENT_PORT = 10001  # Ray Client's port where a ray:// address names none


class Backend(enum.Enum):
  MUJOCO = "mujoco"  # MuJoCo C on CPU cores
  WARP = "warp"  # MuJoCo Warp: locally one worker process per GPU, one GPU per Ray task


@dataclasses.dataclass(frozen=True, kw_only=True)
class WarpSolverSettings:
  """The Warp backend's constraint solve, the study file's ``[warp]`` table (used only when
  backend = warp). Each setting is evaluate's: a value, "scene" (the scene's, as MuJoCo C runs
  it) or None (not given: api.SOFT_WARP_SOLVE's for soft moduli, the scene's for stiff ones).

  Attributes:
    tolerance: constraint-solver tolerance [-] (scene: 1e-6; soft default 1e-4).
    iterations: solver iteration cap [-] (scene: 1,000; soft default 50). A batch iterates until
      its slowest world stops, so the cap bounds every step's cost.
    solver: "cg" or "newton" (scene: CG below E = 1e8 Pa, Newton from there on).
    shared_moduli: an evaluate call's soft moduli as worlds of one batch per phase (backends.
      warp_moduli; None: evaluate's default, shared); false: one battery per modulus.
  """

  tolerance: float | str | None = None
  iterations: int | str | None = None
  solver: str | None = None
  shared_moduli: bool | None = None

  def __post_init__(self):
    from mjdefgrasp.api import check_warp_options

    object.__setattr__(self, "solver", check_warp_options(self.tolerance, self.iterations, self.solver, prefix="warp."))

  def evaluate_options(self) -> dict:
    """The settings given, as ``evaluate``'s keyword arguments."""
    given = {"warp_tolerance": self.tolerance, "warp_iterations": self.iterations, "warp_solver": self.solver,
             "warp_shared_moduli": self.shared_moduli}
    return {key: value for key, value in given.items() if value is not None}


@dataclasses.dataclass(frozen=True, kw_only=True)
class ObjectSpec:
  """source: primitive name or mesh path; scale: mesh file units to metres."""

  source: str
  scale: float = 1.0

  @property
  def name(self) -> str:
    from mjdefgrasp.mesh import primitives

    return self.source if primitives.is_primitive(self.source) else pathlib.Path(self.source).stem


@dataclasses.dataclass(frozen=True, kw_only=True)
class StudyConfig:
  """A study.

  Attributes:
    objects: the objects (primitive names or mesh paths).
    moduli: Young's moduli [Pa]; each unit replaces ``material.young``.
    material: everything of the material but E (model, Poisson ratio, density [kg/m³], friction, damping [s]).
    grasps: antipodal samples per object (seeded by ``seed``), or a grasp file used for every object.
    tests: test names (pickup, reorient, linear, angular).
    seed: grasp-sampler seed.
    backend: simulation engine.
    warp: the Warp backend's solver settings (backend = warp only).
    timestep: simulation step [s] of every unit's scene on either backend (None: the scene's,
      1 ms); the contacts stay as stiff and the hand gains follow it (SceneConfig.with_timestep).
    protocol: the grasp protocol, with any overrides applied.
    dynamic: the dynamic tests' settings (reorient, linear, angular), with any overrides applied.
    out: study root directory.
    jobs: CPU cores of a local MuJoCo C study (None: all); a Warp study runs gpu_workers() workers.
    gpus: GPUs a local Warp study uses (None: every visible one).
    units_per_gpu: Warp units run at once on each GPU, one worker process each (Ray: each task
      asks for 1/units_per_gpu of a GPU). A unit's batches of 50 to a few hundred worlds leave a
      large card mostly idle and its CPU phases (meshing, MuJoCo C settling, model upload) leave
      it idle altogether; several units share it. Kernels of different processes run side by side
      only under NVIDIA MPS; without it the card time-slices between them and only those idle
      phases overlap.
    moduli_per_call: Warp: up to this many of an object's moduli run in one ``evaluate`` call,
      their batteries side by side on the card, one CUDA stream each (None, the default: all of
      them). The kernels of one process overlap without MPS: three moduli of the 312-node box at
      once ran 1.23 × (2 ms step) and 1.39 × (1 ms) the throughput of one battery after another on
      an H100 (README, Figures). Each call holds its units' models in GPU memory at once, and one
      call runs on one card: a study with fewer objects than GPUs spreads wider with 1. MuJoCo C
      runs one modulus per call.
  """

  objects: tuple[ObjectSpec, ...]
  moduli: tuple[float, ...]
  material: Material = Material()
  grasps: int | str = 50
  tests: tuple[str, ...] = ("pickup",)
  seed: int = 0
  backend: Backend = Backend.MUJOCO
  warp: WarpSolverSettings = WarpSolverSettings()
  timestep: float | None = None
  protocol: ProtocolConfig = ProtocolConfig()
  dynamic: DynamicConfig = DynamicConfig()
  out: pathlib.Path = pathlib.Path("mjdefgrasp-study")
  jobs: int | None = None
  gpus: int | None = None
  units_per_gpu: int = 1
  moduli_per_call: int | None = None

  def __post_init__(self):
    if not self.objects:
      raise InputError("the study names no object")
    if not self.moduli:
      raise InputError("the study names no Young's modulus")
    names = [o.name for o in self.objects]
    duplicates = sorted({n for n in names if names.count(n) > 1})
    if duplicates:
      raise InputError(f"two objects share the name {duplicates[0]!r}; results are keyed by name")
    if len(set(self.moduli)) != len(self.moduli):
      raise InputError("a Young's modulus is listed twice")
    for e in self.moduli:
      dataclasses.replace(self.material, young=e)  # validates E
    unknown = [t for t in self.tests if t not in defgraspsim.MODES]
    if unknown or not self.tests:
      raise InputError(f"unknown test {unknown[0] if unknown else ''!r}; available: {', '.join(defgraspsim.MODES)}")
    if isinstance(self.grasps, int) and self.grasps < 1:
      raise InputError(f"grasps must be at least 1, got {self.grasps}")
    if self.jobs is not None and self.jobs < 1:
      raise InputError(f"jobs must be at least 1, got {self.jobs}")
    if self.gpus is not None and self.gpus < 1:
      raise InputError(f"gpus must be at least 1, got {self.gpus}")
    if self.units_per_gpu < 1:
      raise InputError(f"units_per_gpu must be at least 1, got {self.units_per_gpu}")
    SceneConfig().with_timestep(self.timestep)  # validates the step
    if self.moduli_per_call is not None and self.moduli_per_call < 1:
      raise InputError(f"moduli_per_call must be at least 1 (0: all of an object's moduli), got {self.moduli_per_call}")


@dataclasses.dataclass(frozen=True, kw_only=True)
class Unit:
  """One work unit: an object at one Young's modulus [Pa]."""

  object: ObjectSpec
  young: float

  @property
  def name(self) -> str:
    return unit_name(self.object.name, self.young)


def units(config: StudyConfig) -> list[Unit]:
  """The study's units, object-major in configuration order."""
  return [Unit(object=o, young=float(e)) for o in config.objects for e in config.moduli]


def calls(config: StudyConfig, pending: list[Unit]) -> list[tuple[Unit, ...]]:
  """The pending units grouped into ``evaluate`` calls, in order: on Warp an object's moduli, up to
  moduli_per_call of them per call; on MuJoCo C one unit per call."""
  size = (config.moduli_per_call or len(config.moduli)) if config.backend is Backend.WARP else 1
  groups: list[list[Unit]] = []
  for unit in pending:
    if groups and groups[-1][0].object == unit.object and len(groups[-1]) < size:
      groups[-1].append(unit)
    else:
      groups.append([unit])
  return [tuple(group) for group in groups]


# -- configuration --------------------------------------------------------------------------

_TOP_KEYS = frozenset({
  "objects", "moduli", "material", "grasps", "tests", "seed", "backend", "warp", "timestep", "protocol", "dynamic", "out",
  "jobs", "gpus", "units_per_gpu", "moduli_per_call",
})


def load_config(path: str | pathlib.Path | None = None, *, preset: str | None = None, overrides: typing.Sequence[str] = ()) -> StudyConfig:
  """Reads a study TOML (or a named preset) and applies ``key=value`` overrides.

  Relative object, grasp-file and ``out`` paths are relative to the TOML file's folder (the
  working directory for presets). Overrides use dotted keys and TOML values:
  ``protocol.pickup.hold_time=0.2``, ``grasps=5``, ``moduli=[2e5]``.
  """
  if (path is None) == (preset is None):
    raise InputError("give either a study file or --preset")
  if preset is not None:
    from mjdefgrasp import presets

    path = presets.preset_path(preset)
    base = pathlib.Path.cwd().resolve()
  else:
    path = pathlib.Path(path)
    base = path.resolve().parent
  try:
    data = tomllib.loads(path.read_text(encoding="utf-8"))
  except FileNotFoundError:
    raise InputError(f"{path}: no such study file") from None
  except IsADirectoryError:
    raise InputError(f"{path}: is a folder, not a study file") from None
  except UnicodeDecodeError:
    raise InputError(f"{path}: not a text (UTF-8 TOML) study file") from None
  except tomllib.TOMLDecodeError as exc:
    raise InputError(f"{path}: not valid TOML ({exc})") from None
  for item in overrides:
    _set(data, item)
  return config_from_dict(data, base=base, source=str(path))


def _set(data: dict, item: str) -> None:
  key, sep, text = item.partition("=")
  if not sep or not key.strip():
    raise InputError(f"--set expects KEY=VALUE, got {item!r}")
  try:
    value = tomllib.loads(f"v = {text}")["v"]
  except tomllib.TOMLDecodeError:
    value = text  # a bare word, e.g. backend=warp
  node = data
  parts = key.strip().split(".")
  for part in parts[:-1]:
    node = node.setdefault(part, {})
    if not isinstance(node, dict):
      raise InputError(f"--set {key}: {part!r} is not a table")
  node[parts[-1]] = value


def config_from_dict(data: dict, *, base: pathlib.Path = pathlib.Path("."), source: str = "study") -> StudyConfig:
  unknown = sorted(set(data) - _TOP_KEYS)
  if unknown:
    raise InputError(f"{source}: unknown key {unknown[0]!r}; known: {', '.join(sorted(_TOP_KEYS))}")

  def resolve(text: str) -> str:
    from mjdefgrasp.mesh import primitives

    if primitives.is_primitive(text) or pathlib.Path(text).is_absolute():
      return text
    return str(base / text)

  objects = []
  for item in _as_list(data.get("objects"), "objects"):
    if isinstance(item, str):
      objects.append(ObjectSpec(source=resolve(item)))
    elif isinstance(item, dict) and "source" in item and set(item) <= {"source", "scale"}:
      scale = item.get("scale", 1.0)
      if isinstance(scale, bool) or not isinstance(scale, (int, float)):
        raise InputError(f"{source}: an object's scale is a number (mesh file units to metres), got {scale!r}")
      objects.append(ObjectSpec(source=resolve(str(item["source"])), scale=float(scale)))
    else:
      raise InputError(f"{source}: each object is a name/path or a table {{source = ..., scale = ...}}, got {item!r}")
  try:
    moduli = tuple(float(e) for e in _as_list(data.get("moduli"), "moduli"))
  except (TypeError, ValueError):
    raise InputError(f"{source}: moduli must be numbers in Pa") from None
  material_table = _table(data, "material", "the material's settings (poisson, density, friction, ...)", source=source)
  if "young" in material_table:
    raise InputError(f"{source}: give Young's moduli as the top-level list 'moduli', not material.young")
  fields = [f.name for f in dataclasses.fields(Material) if f.name != "young"]
  unknown_material = sorted(set(material_table) - set(fields))
  if unknown_material:
    raise InputError(f"{source}: unknown material key {unknown_material[0]!r}; known: {', '.join(fields)}")
  try:
    material = Material(**material_table)
  except (TypeError, ValueError) as exc:
    raise InputError(f"{source}: material: {exc}") from None
  grasps = data.get("grasps", 50)
  if isinstance(grasps, str):
    grasps = resolve(grasps)
  elif not isinstance(grasps, int) or isinstance(grasps, bool):
    raise InputError(f"{source}: grasps must be a count or a grasp file, got {grasps!r}")
  tests = data.get("tests", ["pickup"])
  tests = tests.split(",") if isinstance(tests, str) else tests
  if not isinstance(tests, (list, tuple)) or not all(isinstance(t, str) for t in tests):
    raise InputError(f"{source}: tests is a list of test names (pickup, reorient, linear, angular), got {data.get('tests')!r}")
  tests = tuple(t.strip().lower() for t in tests)
  try:
    backend = Backend(str(data.get("backend", "mujoco")).lower())
  except ValueError:
    raise InputError(f"{source}: unknown backend {data.get('backend')!r}; choose one of {', '.join(b.value for b in Backend)}") from None
  warp_table = _table(data, "warp", "settings (tolerance, iterations, solver, shared_moduli)", source=source)
  warp = _replace(WarpSolverSettings(), warp_table, where="warp.", source=source)
  # ``preset = "paper" | "reference"`` sets both tables' base; their other keys override it
  protocol_table = _table(data, "protocol", "protocol settings (preset, pickup.hold_time, ...)", source=source)
  preset = str(protocol_table.pop("preset", "paper"))
  try:
    protocol_base, dynamic_base = presets.battery(preset)
  except InputError:
    raise InputError(f"{source}: protocol.preset must be 'paper' or 'reference', got {preset!r}") from None
  protocol = _replace(protocol_base, protocol_table, where="protocol.", source=source)
  dynamic = _replace(dynamic_base, _table(data, "dynamic", "dynamic-test settings (fork_delay, linear, ...)", source=source),
                     where="dynamic.", source=source)
  out = pathlib.Path(str(data.get("out", "mjdefgrasp-study")))
  timestep = data.get("timestep")
  if timestep is not None and (not isinstance(timestep, (int, float)) or isinstance(timestep, bool)):
    raise InputError(f"{source}: timestep must be a step in seconds, got {timestep!r}")

  def count(key: str, default: int | None, *, zero_is_default: bool = False, minimum: int | None = None) -> int | None:
    value = data.get(key)
    if value is None:
      return default
    if not isinstance(value, int) or isinstance(value, bool) or (minimum is not None and value < minimum):
      at_least = "" if minimum is None else f" >= {minimum}"
      raise InputError(f"{source}: {key} must be a whole number{at_least}, got {value!r}")
    return default if zero_is_default and value == 0 else value

  return StudyConfig(
    objects=tuple(objects),
    moduli=moduli,
    material=material,
    grasps=grasps,
    tests=tests,
    seed=count("seed", 0, minimum=0),
    backend=backend,
    warp=warp,
    timestep=None if timestep is None else float(timestep),
    protocol=protocol,
    dynamic=dynamic,
    out=out if out.is_absolute() else base / out,
    jobs=count("jobs", None, zero_is_default=True),  # 0: every core / every GPU
    gpus=count("gpus", None, zero_is_default=True),
    units_per_gpu=count("units_per_gpu", 1),
    moduli_per_call=count("moduli_per_call", 0) or None,  # 0 (the default): all of an object's moduli
  )


def _table(data: dict, key: str, what: str, *, source: str) -> dict:
  """data[key] as a (copied) dict, {} when absent; InputError when it is not a table."""
  value = data.get(key, {})
  if not isinstance(value, dict):
    raise InputError(f"{source}: {key} is a table of {what}, got {value!r}")
  return dict(value)


def _as_list(value, name: str) -> list:
  if value is None:
    raise InputError(f"the study needs '{name}'")
  return list(value) if isinstance(value, (list, tuple)) else [value]


def _replace(obj, overrides: dict, *, where: str, source: str):
  hints = typing.get_type_hints(type(obj))
  names = [f.name for f in dataclasses.fields(obj)]
  changes = {}
  for key, value in overrides.items():
    if key not in names:
      raise InputError(f"{source}: unknown setting {where}{key}; known: {', '.join(names)}")
    current = getattr(obj, key)
    if dataclasses.is_dataclass(current):
      if not isinstance(value, dict):
        raise InputError(f"{source}: {where}{key} is a table of settings, got {value!r}")
      changes[key] = _replace(current, value, where=f"{where}{key}.", source=source)
    elif isinstance(current, tuple):
      if not isinstance(value, (list, tuple)):
        raise InputError(f"{source}: {where}{key} is a list, got {value!r}")
      changes[key] = tuple(value)
    else:
      changes[key] = _coerce(value, hints.get(key), name=f"{where}{key}", source=source)
  try:
    return dataclasses.replace(obj, **changes)
  except InputError as exc:  # a value out of its range (the dataclass's own check)
    raise InputError(f"{source}: {where}{exc}") from None


def _coerce(value, hint, *, name: str, source: str):
  bad = InputError(f"{source}: {name} cannot be {value!r}")
  options = typing.get_args(hint)
  if type(None) in options:  # X | None, or X | str | None: TOML has no null, so the value is an X or a word
    if str in options and isinstance(value, str):
      return value  # a word ("scene"), which the dataclass checks
    kinds = [option for option in options if option not in (type(None), str)] or [str]
    if len(kinds) == 1:
      hint = kinds[0]
  if isinstance(hint, type) and issubclass(hint, enum.Enum):
    try:
      return hint(value)
    except ValueError:
      raise InputError(f"{source}: {name} must be one of {', '.join(str(m.value) for m in hint)}") from None
  if hint is bool:
    if not isinstance(value, bool):
      raise bad
    return value
  if hint is int:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or int(value) != value:
      raise bad
    return int(value)
  if hint is float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
      raise bad
    return float(value)
  return value


def config_hash(config: StudyConfig) -> str:
  """Hash of what makes a unit's results: everything but the object/moduli lists, out and jobs
  (so a study can be extended by more objects or moduli, and rerun on other hardware)."""
  grasps = config.grasps
  if isinstance(grasps, str):
    grasps = {"file": hashlib.sha256(pathlib.Path(grasps).read_bytes()).hexdigest()}
  plain = {
    "material": {k: v for k, v in dataclasses.asdict(config.material).items() if k != "young"},
    "grasps": grasps,
    "tests": list(config.tests),
    "seed": config.seed,
    "backend": config.backend.value,
    "protocol": dataclasses.asdict(config.protocol),
    "dynamic": dataclasses.asdict(config.dynamic),
    "node_mass": NODE_MASS_MODEL,
  }
  if config.backend is Backend.WARP:
    from mjdefgrasp.backends import warp as warp_backend

    plain["warp_settings"] = warp_backend.hashed_settings()
    if config.warp.evaluate_options():  # only when given, so earlier studies' hashes still resume
      plain["warp"] = dataclasses.asdict(config.warp)
    from mjdefgrasp.api import soft_solve_defaults

    # the soft moduli's default solve (evaluate's, where a setting is not given): a study from
    # before it simulated the scene's, so it must not resume into one that takes it
    soft_defaults = soft_solve_defaults(config.warp.tolerance, config.warp.iterations, config.warp.solver)
    if soft_defaults:
      plain["warp_soft_solve"] = soft_defaults
  if config.timestep is not None:  # the same
    plain["timestep"] = config.timestep
  return hashlib.sha256(json.dumps(plain, sort_keys=True, default=_plain).encode()).hexdigest()


def _unit_hash(study_hash: str, unit: Unit) -> str:
  # A mesh file is identified by its content, so moving the study or its files keeps it finished.
  source = pathlib.Path(unit.object.source)
  identity = hashlib.sha256(source.read_bytes()).hexdigest() if source.is_file() else unit.object.source
  text = json.dumps([study_hash, identity, unit.object.scale, unit.young])
  return hashlib.sha256(text.encode()).hexdigest()


def _plain(value):
  if isinstance(value, enum.Enum):
    return value.value
  if isinstance(value, np.generic):
    return value.item()
  if isinstance(value, pathlib.Path):
    return str(value)
  raise TypeError(f"cannot serialise {type(value).__name__}")


# -- layout ---------------------------------------------------------------------------------


PARTITION_COLUMNS = ("object", "young")


def partitioning():
  """The hive partitioning of ``table/`` with its column types (pyarrow.dataset)."""
  import pyarrow as pa
  import pyarrow.dataset as ds

  return ds.partitioning(pa.schema([("object", pa.string()), ("young", pa.float64())]), flavor="hive")


@dataclasses.dataclass(frozen=True)
class StudyLayout:
  root: pathlib.Path

  def partition_file(self, unit: Unit) -> pathlib.Path:
    name = urllib.parse.quote(unit.object.name, safe="")
    return self.root / TABLE_DIR / f"object={name}" / f"young={unit.young!r}" / PART_FILE

  def manifest_file(self, unit: Unit) -> pathlib.Path:
    return self.root / MANIFEST_DIR / f"{unit.name}.json"

  def work_dir(self, call: tuple[Unit, ...]) -> pathlib.Path:
    """An evaluate call's working folder (per-grasp resume): a lone unit's keeps its name."""
    return self.root / UNITS_DIR / "+".join(u.name for u in call)

  def entries(self) -> dict[str, dict]:
    folder = self.root / MANIFEST_DIR
    if not folder.is_dir():
      return {}
    entries = {}
    for path in sorted(folder.glob("*.json")):
      try:
        entries[path.stem] = json.loads(path.read_text())
      except json.JSONDecodeError as exc:
        raise InputError(f"{path}: damaged manifest entry ({exc.msg}); delete it to redo that unit") from None
    return entries

  def finished(self, study_units: list[Unit], study_hash: str) -> set[str]:
    entries = self.entries()
    done = set()
    for unit in study_units:
      entry = entries.get(unit.name)
      if entry is None or entry.get("unit_hash") != _unit_hash(study_hash, unit):
        continue
      if all((self.root / f).is_file() for f in entry.get("files", ())):
        done.add(unit.name)
    return done


def read_table(root: str | pathlib.Path) -> pd.DataFrame:
  """The study's table: every unit with a manifest entry, in (object, E, grasp) order."""
  layout = StudyLayout(pathlib.Path(root))
  frames = []
  for entry in layout.entries().values():
    if not entry.get("rows"):
      continue
    part = pd.read_parquet(layout.root / entry["table"])
    part.insert(0, "object", entry["object"])
    part.insert(2, "young", float(entry["young"]))
    frames.append(part)
  if not frames:
    return defgraspsim.normalize_table(pd.DataFrame())
  return defgraspsim.normalize_table(pd.concat(frames, ignore_index=True))


# -- checks before any simulation -----------------------------------------------------------


def _object_sizes(config: StudyConfig) -> dict[str, tuple[int, int]]:
  from mjdefgrasp.mesh.source import load_object

  sizes = {}
  for spec in config.objects:
    obj = load_object(spec.source, scale=spec.scale)
    sizes[spec.name] = (obj.tet.num_nodes, obj.tet.num_elements)
  return sizes


def grasps_per_unit(config: StudyConfig) -> int:
  if isinstance(config.grasps, int):
    return config.grasps
  from mjdefgrasp.grasps.io import load_grasps

  return len(load_grasps(config.grasps))


def estimate_bytes(config: StudyConfig, pending: list[Unit], sizes: dict[str, tuple[int, int]]) -> int:
  """Disk the pending units will need [B]: per grasp, the reference arrays in the unit's
  partial/ and arrays/ files and in each test's DefGraspSim file, uncompressed."""
  count = grasps_per_unit(config)
  total = 0
  for unit in pending:
    n, t = sizes[unit.object.name]
    common = BYTES_PER_VALUE * (3 * 3 * n + 3 * t + 8 * defgraspsim.NUM_DIRECTIONS)
    reorient = BYTES_PER_VALUE * defgraspsim.NUM_DIRECTIONS * defgraspsim.REORIENT_STATES * (3 * n + t)
    per_grasp = common * (2 + len(config.tests)) + (3 * reorient if "reorient" in config.tests else 0)
    total += count * per_grasp
  return int(total * DISK_SAFETY_FACTOR) + DISK_MARGIN_BYTES


def check_output(root: pathlib.Path, needed_bytes: int) -> None:
  """Raises InputError unless `root` can be created, written and has `needed_bytes` free."""
  try:
    root.mkdir(parents=True, exist_ok=True)
    probe = root / f".write-test-{os.getpid()}"
    probe.write_bytes(b"ok")
    probe.unlink()
  except OSError as exc:
    raise InputError(f"{root}: output directory is not writable ({exc.strerror or exc})") from None
  free = shutil.disk_usage(root).free
  if free < needed_bytes:
    raise InputError(
      f"{root}: the study needs about {needed_bytes / 1e9:.2f} GB and only {free / 1e9:.2f} GB are free; free space or choose another out"
    )


def _check_runnable(config: StudyConfig) -> None:
  from mjdefgrasp import api

  api.parse_tests(config.tests)  # tests this build of evaluate knows (InputError otherwise)
  if config.backend is not Backend.MUJOCO and "backend" not in inspect.signature(api.evaluate).parameters:
    raise InputError(f"the {config.backend.value} backend is not available in this build of mjdefgrasp.evaluate")


def check_ray_address(address: str) -> None:
  """Raises InputError unless Ray is installed and a Ray cluster can be joined at `address`
  (HOST:PORT or ray://HOST[:PORT]; auto: the one RAY_ADDRESS names, where it is set):
  something must answer a TCP connect there within RAY_CONNECT_TIMEOUT."""
  try:
    import ray
  except ImportError:
    raise InputError("--ray needs Ray: pip install 'mjdefgrasp[ray]'") from None
  if ray.is_initialized():
    return  # the session in use is kept
  given = address
  if address == "auto":
    # ray.init(address="auto") takes RAY_ADDRESS first, and waits on it for ever where nothing answers
    address = os.environ.get("RAY_ADDRESS", "").strip() or "auto"
    given = "auto" if address == "auto" else f"auto (RAY_ADDRESS={address})"
  if address in ("auto", "local"):
    return  # Ray finds a running cluster on this machine (or says at once that there is none), or starts one
  host, port = _ray_host_port(address, given=given)
  try:
    socket.create_connection((host, port), timeout=RAY_CONNECT_TIMEOUT).close()
  except OSError as exc:
    reason = exc.strerror or str(exc) or "no answer"
    raise InputError(f"--ray {given}: no Ray cluster can be reached there ({reason}); "
                     "give the head node's HOST:PORT, auto or local") from None


def join_ray(address: str) -> str:
  """Joins (or, for local, starts) the Ray cluster at `address` unless a session is in use, and
  says what it joined; raises InputError where Ray refuses, as for auto with no cluster running
  on this machine. Where something other than a Ray head answers check_ray_address's connect,
  Ray either refuses at once (its token check, where this machine holds no token) or retries its
  GCS connection for minutes; either way nothing is written before this returns."""
  import ray  # check_ray_address has checked it is there

  if not ray.is_initialized():
    try:
      # "local" starts a cluster of its own even where RAY_ADDRESS is set. Ray's INFO lines
      # ("Connecting to existing Ray cluster ...") would stand before a refusal's one line.
      ray.init(address=address, logging_level="warning")
    except ConnectionError as exc:
      _ray_refused(address, exc)
  resources = ray.cluster_resources()
  return f"Ray cluster {address}: {int(resources.get('CPU', 0))} CPUs, {int(resources.get('GPU', 0))} GPUs"


def _ray_refused(address: str, exc: ConnectionError) -> typing.NoReturn:
  if address == "auto" and not os.environ.get("RAY_ADDRESS", "").strip():
    raise InputError("--ray auto: no Ray cluster runs on this machine and RAY_ADDRESS is not set; "
                     "start one (ray start --head), or give HOST:PORT or local") from None
  first_line = (str(exc).strip().splitlines() or ["no Ray cluster found"])[0]
  raise InputError(f"--ray {address}: Ray joined no cluster there ({first_line})") from None


def _ray_host_port(address: str, *, given: str | None = None) -> tuple[str, int]:
  client = address.startswith(RAY_CLIENT_PREFIX)
  rest = address.removeprefix(RAY_CLIENT_PREFIX)
  host, colon, port = rest.rpartition(":")
  if client and (not colon or "]" in port):  # ray://HOST or ray://[IPv6] without a port
    host, port = rest, str(RAY_CLIENT_PORT)
  host = host.removeprefix("[").removesuffix("]")  # [IPv6]:PORT
  if not host or not port.isdigit() or not 0 < int(port) < 2**16:
    raise InputError(f"--ray {given or address}: not a Ray address; give HOST:PORT (a port of 1 to 65535), "
                     "ray://HOST[:PORT], auto or local")
  return host, int(port)


def _write_study_file(layout: StudyLayout, config: StudyConfig, study_hash: str) -> None:
  from mjdefgrasp.api import _versions

  path = layout.root / STUDY_FILE
  if path.exists():
    try:
      previous = json.loads(path.read_text()).get("hash")
    except json.JSONDecodeError:
      previous = None
    if previous is not None and previous != study_hash:
      raise InputError(f"{layout.root} holds a study of a different configuration; choose another out or delete it")
  info = {"hash": study_hash, "config": dataclasses.asdict(config), "versions": _versions(), "command": sys.argv}
  atomic_write(path, lambda p: p.write_text(json.dumps(info, indent=2, default=_plain)))


# -- execution ------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True, kw_only=True)
class CallTask:
  """Everything a worker needs to run one ``evaluate`` call (picklable; no open files): units of
  one object at distinct moduli; material: theirs but E."""

  units: tuple[Unit, ...]
  material: Material
  grasps: int | str
  tests: tuple[str, ...]
  seed: int
  backend: Backend
  warp: WarpSolverSettings
  timestep: float | None
  protocol: ProtocolConfig
  dynamic: DynamicConfig
  work_dir: str
  jobs: int
  progress: bool


@dataclasses.dataclass(frozen=True, kw_only=True)
class UnitOutput:
  """A finished unit as the driver publishes it. table: its rows; arrays: reference-named, rows
  in grasp-id order; nodes, elements: mesh size; wall_time: the duration of its task [s] (shared
  by the units of one evaluate call)."""

  unit: Unit
  table: pd.DataFrame
  arrays: dict[str, np.ndarray]
  nodes: int
  elements: int
  wall_time: float


def run_call(task: CallTask) -> list[UnitOutput]:
  """Runs the task's units through one ``evaluate`` call (resuming per grasp in its work dir) and
  returns them in the task's order."""
  from mjdefgrasp.api import evaluate

  started = time.perf_counter()
  work = pathlib.Path(task.work_dir)
  # On a cluster without a shared filesystem the driver's folder does not exist on the node:
  # work in node-local scratch (losing only per-grasp resume for that task).
  scratch = None if work.parent.is_dir() else tempfile.TemporaryDirectory(prefix="mjdefgrasp-unit-")
  if scratch is not None:
    work = pathlib.Path(scratch.name)
  try:
    kwargs = {"backend": task.backend.value} if task.backend is not Backend.MUJOCO else {}
    if task.backend is Backend.WARP:
      from mjdefgrasp.backends import warp as warp_backend

      # without a CUDA device the study still runs, slowly, on Warp's CPU device (gpu_workers: one worker)
      kwargs.update(task.warp.evaluate_options(), device="cuda" if warp_backend.cuda_available() else "cpu")
    if "dynamic" in inspect.signature(evaluate).parameters:
      kwargs["dynamic"] = task.dynamic
    if task.timestep is not None:
      kwargs["scene_config"] = SceneConfig().with_timestep(task.timestep)
    obj = task.units[0].object
    table = evaluate(
      obj.source,
      young=tuple(u.young for u in task.units),
      material=task.material,
      grasps=task.grasps,
      tests=task.tests,
      out=work,
      seed=task.seed,
      jobs=task.jobs,
      scale=obj.scale,
      protocol=task.protocol,
      progress=task.progress,
      **kwargs,
    )
    size = json.loads((work / "run.json").read_text())["objects"][obj.name]
    arrays = {}
    for unit in task.units:
      arrays_file = work / "arrays" / f"{unit.name}.h5"
      arrays[unit.name] = defgraspsim.read_arrays(arrays_file) if arrays_file.exists() else {}
  finally:
    if scratch is not None:
      scratch.cleanup()
  wall_time = time.perf_counter() - started
  return [
    UnitOutput(
      unit=unit, table=table[table.young == unit.young].reset_index(drop=True), arrays=arrays[unit.name],
      nodes=int(size["nodes"]), elements=int(size["elements"]), wall_time=wall_time,
    )
    for unit in task.units
  ]


def parallelism(n_units: int, grasps: int, cores: int) -> tuple[int, int]:
  """(units run at once, evaluate worker processes per unit) for `cores` cores.

  ``evaluate`` already spreads a unit's grasps over processes, so units run one at a time with
  all cores when a unit has at least as many grasps as there are cores (the paper's 50 grasps),
  which also keeps one unit's models in memory. Units with fewer grasps than cores would leave
  cores idle, so several run at once; units × jobs never exceeds the cores (no oversubscription).
  """
  at_once = max(1, min(n_units, cores // max(1, grasps)))
  return at_once, max(1, cores // at_once)


@dataclasses.dataclass(frozen=True, kw_only=True)
class StudyReport:
  """units: all of the study's; skipped: finished before this run; ran: finished by it."""

  root: pathlib.Path
  units: tuple[str, ...]
  skipped: tuple[str, ...]
  ran: tuple[str, ...]
  table: pd.DataFrame | None


def run(
  config: StudyConfig,
  *,
  ray_address: str | None = None,
  dry_run: bool = False,
  progress: bool = True,
  stream: typing.TextIO | None = None,
) -> StudyReport:
  """Runs (or, with dry_run, only plans) the study; returns what it did.

  ray_address: None runs locally; "auto" or "HOST:PORT" joins a Ray cluster, "local" starts one
  on this machine; an already initialised Ray session is used as it is.
  """
  stream = stream or sys.stderr
  layout = StudyLayout(pathlib.Path(config.out))
  study_units = units(config)
  study_hash = config_hash(config)
  done = layout.finished(study_units, study_hash)
  pending = [u for u in study_units if u.name not in done]
  sizes = _object_sizes(config)
  if dry_run:
    if pending and ray_address is not None:
      check_ray_address(ray_address)  # the plan is of a run that could start
    print(describe_plan(config, layout, study_units, done, sizes), file=stream)
    return StudyReport(root=layout.root, units=tuple(u.name for u in study_units), skipped=tuple(sorted(done)), ran=(), table=None)

  _check_runnable(config)
  if pending and ray_address is not None:
    check_ray_address(ray_address)
    print(join_ray(ray_address), file=stream)  # before anything is written: Ray's refusals are bad input too
  check_output(layout.root, estimate_bytes(config, pending, sizes))
  _write_study_file(layout, config, study_hash)
  (layout.root / UNITS_DIR).mkdir(exist_ok=True)  # its presence tells workers the filesystem is shared
  total = len(study_units)
  print(f"study {layout.root}: {total} units, {len(done)} finished before, {len(pending)} to run", file=stream)
  finished = [len(done)]

  def publish_output(output: UnitOutput) -> None:
    publish(layout, output, tests=config.tests, unit_hash=_unit_hash(study_hash, output.unit))
    finished[0] += 1
    table = output.table
    ok = int((table.status == "ok").sum()) if len(table) else 0
    print(
      f"[{finished[0]}/{total}] {output.unit.name}: {len(table)} grasps ({ok} ok) in {output.wall_time:.1f} s",
      file=stream,
      flush=True,
    )

  if pending:
    count = grasps_per_unit(config)
    if ray_address is not None:
      _run_ray(config, layout, calls(config, pending), count, publish_output)
    else:
      _run_local(config, layout, calls(config, pending), count, progress, publish_output)
  table = read_table(layout.root)
  atomic_write(layout.root / RESULTS_FILE, lambda p: table.to_parquet(p, index=False))
  return StudyReport(
    root=layout.root,
    units=tuple(u.name for u in study_units),
    skipped=tuple(u.name for u in study_units if u.name in done),
    ran=tuple(u.name for u in pending),
    table=table,
  )


def _task(config: StudyConfig, layout: StudyLayout, call: tuple[Unit, ...], *, jobs: int, progress: bool) -> CallTask:
  return CallTask(
    units=call,
    material=config.material,
    grasps=config.grasps,
    tests=config.tests,
    seed=config.seed,
    backend=config.backend,
    warp=config.warp,
    timestep=config.timestep,
    protocol=config.protocol,
    dynamic=config.dynamic,
    work_dir=str(layout.work_dir(call)),
    jobs=jobs,
    progress=progress,
  )


def cuda_device_count() -> int:
  """CUDA devices visible to this process (0 without Warp or a driver)."""
  try:
    from mjdefgrasp.backends import warp_init
  except ImportError:  # no Warp
    return 0
  return warp_init.cuda_device_count()


def _pin_gpu(devices) -> None:
  """Worker initializer: this process sees only the next free GPU of `devices` (a queue).

  Runs before the worker imports Warp (units import it lazily), so CUDA_VISIBLE_DEVICES decides
  which card the worker's "cuda" device is.
  """
  os.environ["CUDA_VISIBLE_DEVICES"] = str(devices.get())


def gpu_pool_options(cards: int, *, per_gpu: int = 1) -> dict:
  """ProcessPoolExecutor options pinning each spawned process to a GPU: the `cards` first of
  CUDA_VISIBLE_DEVICES (or devices 0 … cards − 1) in turn, at most `per_gpu` processes each."""
  import multiprocessing

  visible = os.environ.get("CUDA_VISIBLE_DEVICES")
  ids = [d.strip() for d in visible.split(",")][:cards] if visible else [str(i) for i in range(cards)]
  devices = multiprocessing.get_context("spawn").Manager().Queue()
  for _ in range(per_gpu):
    for device in ids:
      devices.put(device)
  return {"initializer": _pin_gpu, "initargs": (devices,)}


def gpu_cards(config: StudyConfig) -> int:
  """GPUs a local Warp study uses: config.gpus or every visible one (0 without CUDA)."""
  visible = cuda_device_count()
  if config.gpus is not None and config.gpus > max(visible, 1):
    raise InputError(f"gpus = {config.gpus} but this machine shows {visible} CUDA device(s)")
  return min(config.gpus, visible) if config.gpus is not None else visible


def gpu_workers(config: StudyConfig, pending: int) -> int:
  """Worker processes of a local Warp study: units_per_gpu per GPU, never more than the pending
  units; one without CUDA (Warp's CPU device)."""
  return max(1, min(gpu_cards(config) * config.units_per_gpu, pending))


def _run_local(config, layout, pending_calls, grasps, progress, publish_output) -> None:
  import multiprocessing
  from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

  cores = config.jobs or os.cpu_count() or 1
  pool_options = {}
  if config.backend is Backend.WARP:
    # units_per_gpu processes per GPU, each pinned to its card; calls queue on the workers
    at_once, jobs = gpu_workers(config, len(pending_calls)), 1
    if at_once > 1:
      pool_options = gpu_pool_options(min(gpu_cards(config), at_once), per_gpu=config.units_per_gpu)
  else:
    at_once, jobs = parallelism(len(pending_calls), grasps, cores)
  if at_once == 1:
    for call in pending_calls:
      for output in run_call(_task(config, layout, call, jobs=jobs, progress=progress)):
        publish_output(output)
    return

  # `spawn`: a forked MuJoCo/OpenGL/Warp state is not safe to reuse.
  context = multiprocessing.get_context("spawn")
  with ProcessPoolExecutor(max_workers=at_once, mp_context=context, **pool_options) as pool:
    running = {pool.submit(run_call, _task(config, layout, call, jobs=jobs, progress=False)) for call in pending_calls}
    while running:
      finished, running = wait(running, return_when=FIRST_COMPLETED)
      for future in finished:
        for output in future.result():
          publish_output(output)


def _run_ray(config, layout, pending_calls, grasps, publish_output) -> None:
  import ray  # run() has joined the cluster (join_ray)

  cluster_cpus = int(ray.cluster_resources().get("CPU", 1))
  node_cpus = max([int(n["Resources"].get("CPU", 0)) for n in ray.nodes() if n.get("Alive")] or [1])
  if config.backend is Backend.WARP:
    cpus, gpus = 1, 1 / config.units_per_gpu
  else:
    _, cpus = parallelism(len(pending_calls), grasps, cluster_cpus)
    cpus, gpus = max(1, min(cpus, node_cpus)), 0
  remote = ray.remote(run_call).options(num_cpus=cpus, num_gpus=gpus, max_retries=0)
  refs = [remote.remote(_task(config, layout, call, jobs=cpus, progress=False)) for call in pending_calls]
  while refs:
    ready, refs = ray.wait(refs, num_returns=1)
    for ref in ready:
      for output in ray.get(ref):
        publish_output(output)


# -- publication ----------------------------------------------------------------------------


def publish(layout: StudyLayout, output: UnitOutput, *, tests: tuple[str, ...], unit_hash: str) -> dict:
  """Writes a finished unit into the study dataset; its manifest entry goes last."""
  unit = output.unit
  table = defgraspsim.normalize_table(output.table)
  files = []
  entry = {"unit": unit.name, "object": unit.object.name, "source": unit.object.source, "young": unit.young, "rows": len(table)}
  if len(table):
    part = layout.partition_file(unit)
    part.parent.mkdir(parents=True, exist_ok=True)
    rows = table.drop(columns=list(PARTITION_COLUMNS))
    atomic_write(part, lambda p: rows.to_parquet(p, index=False))
    entry["table"] = str(part.relative_to(layout.root))
    files.append(entry["table"])
    exported = defgraspsim.write_unit(
      layout.root / EXPORT_DIR, table, output.arrays, tests=tests, nodes=output.nodes, elements=output.elements
    )
    entry["defgraspsim"] = [str(p.relative_to(layout.root)) for p in exported]
    files += entry["defgraspsim"]
  entry.update(
    files=files,
    sha256={f: _sha256(layout.root / f) for f in files},
    unit_hash=unit_hash,
    wall_time=output.wall_time,
    sim_time=float(table.sim_time.sum()) if len(table) else 0.0,
    finished_at=time.strftime("%Y-%m-%dT%H:%M:%S%z"),
  )
  manifest = layout.manifest_file(unit)
  manifest.parent.mkdir(parents=True, exist_ok=True)
  atomic_write(manifest, lambda p: p.write_text(json.dumps(entry, indent=2)))
  return entry


def _sha256(path: pathlib.Path) -> str:
  digest = hashlib.sha256()
  with open(path, "rb") as f:
    for block in iter(lambda: f.read(1 << 20), b""):
      digest.update(block)
  return digest.hexdigest()




# -- cost estimate --------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True, kw_only=True)
class CostEstimate:
  """core_seconds: estimated single-core wall time of the pending grasps [s]; per_unit: the same
  per pending unit [s]; source: where the rate came from."""

  core_seconds: float
  per_unit: dict[str, float]
  source: str


def _measured_rows(layout: StudyLayout) -> pd.DataFrame:
  """sim_time/wall_time of every grasp finished so far, published or still in a unit's partial/."""
  rows = []
  for path in sorted((layout.root / UNITS_DIR).glob("*/partial/*/grasp_*.npz")):
    with np.load(path) as data:
      row = json.loads(str(data["__row__"]))
    rows.append({"object": row["object"], "sim_time": row.get("sim_time"), "wall_time": row.get("wall_time"), "unit": path.parent.name, "grasp_id": row["grasp_id"]})
  frame = pd.DataFrame(rows, columns=["object", "sim_time", "wall_time", "unit", "grasp_id"])
  return frame.dropna(subset=["sim_time", "wall_time"])


def simulated_seconds_per_grasp(config: StudyConfig) -> float:
  """Simulated time of one grasp's tests from the protocol [s], each direction run to its end.

  Squeeze + lowering + hold (the pickup, which also carries the linear and angular forks); the
  reorientation's raised squeeze, lowering and fork delay, then 16 turns to the last angle; 16
  linear and 16 angular ramps of their full duration. A grasp that fails early costs less.
  """
  from mjdefgrasp.protocol.directions import NUM_DIRECTIONS

  pickup, dynamic = config.protocol.pickup, config.dynamic
  total = SQUEEZE_SIM_SECONDS + pickup.lowering_time + pickup.hold_time
  if "reorient" in config.tests:
    turn = dynamic.reorient
    ramp_angle = 0.5 * turn.angular_speed * turn.spin_up_time
    per_direction = turn.spin_up_time + (turn.angles[-1] - ramp_angle) / turn.angular_speed
    total += SQUEEZE_SIM_SECONDS + pickup.lowering_time + dynamic.fork_delay + NUM_DIRECTIONS * per_direction
  for name, ramp in (("linear", dynamic.linear), ("angular", dynamic.angular)):
    if name in config.tests:
      total += NUM_DIRECTIONS * ramp.duration
  return total


def estimate_cost(config: StudyConfig, layout: StudyLayout, pending: list[Unit], sizes: dict[str, tuple[int, int]]) -> CostEstimate:
  """Pending single-core time from measured step rates.

  The rate is wall seconds per simulated second per tetrahedron, taken from the grasps this study
  already finished (their sim_time and wall_time columns, partial units included), per object
  where that object was measured, else the study's mean over objects, else the built-in rate
  measured on the dev machine. Simulated time per grasp is the measured mean, else
  simulated_seconds_per_grasp (the protocol's times, an upper bound).
  """
  measured = _measured_rows(layout)
  count = grasps_per_unit(config)
  if len(measured):
    measured = measured.assign(elements=measured.object.map(lambda o: sizes.get(o, (0, np.nan))[1]))
    measured = measured.dropna(subset=["elements"])
  if len(measured):
    rate_by_object = (measured.groupby("object").wall_time.sum() / measured.groupby("object").apply(lambda g: (g.sim_time * g.elements).sum())).to_dict()
    mean_rate = float(measured.wall_time.sum() / (measured.sim_time * measured.elements).sum())
    sim_per_grasp = float(measured.sim_time.mean())
    source = f"rates measured on {len(measured)} finished grasps"
  else:
    rate_by_object = {}
    mean_rate = DEFAULT_WALL_PER_SIM_SECOND_PER_ELEMENT
    sim_per_grasp = simulated_seconds_per_grasp(config)
    source = (
      f"built-in rate {DEFAULT_WALL_PER_SIM_SECOND_PER_ELEMENT:.2g} s per simulated s per element (nothing measured yet),"
      f" {sim_per_grasp:.1f} simulated s per grasp (every direction run to its end: an upper bound)"
    )
  done_grasps = measured.groupby("unit").grasp_id.nunique().to_dict() if len(measured) else {}
  per_unit = {}
  for unit in pending:
    elements = sizes[unit.object.name][1]
    left = max(0, count - done_grasps.get(unit.name, 0))
    per_unit[unit.name] = left * sim_per_grasp * rate_by_object.get(unit.object.name, mean_rate) * elements
  return CostEstimate(core_seconds=float(sum(per_unit.values())), per_unit=per_unit, source=source)


def _warp_label(warp: WarpSolverSettings) -> str:
  from mjdefgrasp.api import SOFT_WARP_SOLVE

  def text(key: str, value) -> str:
    return f"{key} {value:g}" if isinstance(value, float) else f"{key} {value}"

  keys = ("tolerance", "iterations", "solver")
  given = [text(key, getattr(warp, key)) for key in keys if getattr(warp, key) is not None]
  # what a soft modulus takes for each setting left out (the stiff ones take the scene's)
  soft = [text(key, getattr(SOFT_WARP_SOLVE, key)) for key in keys
          if getattr(warp, key) is None and getattr(SOFT_WARP_SOLVE, key) is not None]
  parts = ([", ".join(given)] if given else []) + ([f"soft moduli's default {', '.join(soft)}"] if soft else [])
  return f" ({'; '.join(parts)})" if parts else ""


def _calls_label(config: StudyConfig, pending: list[Unit]) -> str:
  groups = calls(config, pending)
  at_once = max((len(g) for g in groups), default=0)
  how = "side by side in each" if config.warp.shared_moduli is False else "in each, the soft ones sharing each batch"
  return f"{len(groups)} evaluate call(s), up to {at_once} moduli {how}"


def describe_plan(config: StudyConfig, layout: StudyLayout, study_units: list[Unit], done: set[str], sizes) -> str:
  pending = [u for u in study_units if u.name not in done]
  cost = estimate_cost(config, layout, pending, sizes)
  cores = config.jobs or os.cpu_count() or 1
  lines = [
    f"study {layout.root}: {len(config.objects)} objects × {len(config.moduli)} moduli = {len(study_units)} units, "
    f"{grasps_per_unit(config)} grasps each, tests {', '.join(config.tests)}, backend {config.backend.value}"
    + (_warp_label(config.warp) + f", {_calls_label(config, pending)}" if config.backend is Backend.WARP else ""),
    f"{'unit':<28} {'elements':>8} {'status':<9} {'est. core-s':>11}",
  ]
  for unit in study_units:
    status = "finished" if unit.name in done else "pending"
    seconds = f"{cost.per_unit[unit.name]:.0f}" if unit.name in cost.per_unit else "-"
    lines.append(f"{unit.name:<28} {sizes[unit.object.name][1]:>8} {status:<9} {seconds:>11}")
  hours = cost.core_seconds / 3600
  lines.append(
    f"estimate: {cost.core_seconds:.0f} core-seconds ({hours:.2f} core-hours, about {hours / cores:.2f} h on {cores} cores) from {cost.source}"
  )
  lines.append(f"disk: about {estimate_bytes(config, pending, sizes) / 1e9:.2f} GB")
  return "\n".join(lines)

