"""``evaluate``: the Python API behind ``mjdefgrasp eval``."""

from __future__ import annotations

import atexit
import dataclasses
import enum
import hashlib
import json
import os
import pathlib
import platform
import sys
import tempfile
from concurrent.futures import ProcessPoolExecutor

import numpy as np
import pandas as pd

from mjdefgrasp.dataset import schema
from mjdefgrasp.dataset.store import ResultStore, unit_name
from mjdefgrasp.errors import InputError
from mjdefgrasp.grasps.io import load_grasps
from mjdefgrasp.grasps.pose import GraspSet
from mjdefgrasp.grasps.sampler import sample_antipodal
from mjdefgrasp.material import Material
from mjdefgrasp.mesh.source import ObjectGeometry, load_object
from mjdefgrasp.protocol.config import ProtocolConfig
from mjdefgrasp.scene import rigid
from mjdefgrasp.scene.build import Scene, SceneConfig, build_scene


class Test(enum.Enum):
  PICKUP = "pickup"


AVAILABLE_TESTS = tuple(Test)


def parse_tests(text: str | tuple) -> tuple[Test, ...]:
  names = text.split(",") if isinstance(text, str) else list(text)
  tests = []
  for name in names:
    name = name.value if isinstance(name, Test) else name.strip().lower()
    try:
      tests.append(Test(name))
    except ValueError:
      raise InputError(f"unknown test {name!r}; available: {', '.join(t.value for t in Test)}") from None
  if not tests:
    raise InputError("no test selected")
  return tuple(dict.fromkeys(tests))


def grasp_candidates(obj: ObjectGeometry, *, grasps: int | str | pathlib.Path | GraspSet, friction: float, seed: int) -> GraspSet:
  """The grasp set: a GraspSet as given, a grasp file, or `grasps` antipodal samples."""
  if isinstance(grasps, GraspSet):
    return grasps
  if isinstance(grasps, (str, pathlib.Path)):
    return load_grasps(grasps)
  if int(grasps) < 1:
    raise InputError(f"--grasps must be at least 1, got {grasps}")
  parts = rigid.convex_parts(obj.surface)
  return sample_antipodal(
    obj.surface, num_grasps=int(grasps), friction=friction, rng=np.random.default_rng(seed), collision_parts=parts
  )


# -- worker side ----------------------------------------------------------------------------
_WORKER_MODELS: dict[str, object] = {}
# MjModel/MjData held in a module global past interpreter shutdown can be freed after MuJoCo's
# own module state and crash the process at exit; drop them first.
atexit.register(_WORKER_MODELS.clear)


# Prepared models kept per worker; tasks arrive grouped by (object, E), so a few suffice.
_MODELS_PER_WORKER = 4


def _grasp_model(key: str, scene: Scene, protocol: ProtocolConfig):
  from mjdefgrasp.backends import mujoco_c

  if key not in _WORKER_MODELS:
    while len(_WORKER_MODELS) >= _MODELS_PER_WORKER:
      _WORKER_MODELS.pop(next(iter(_WORKER_MODELS)))
    _WORKER_MODELS[key] = mujoco_c.prepare(scene, protocol)
  return _WORKER_MODELS[key]


def _evaluate_grasp(task):
  from mjdefgrasp.backends import mujoco_c

  key, scene, protocol, grasp_id, pose = task
  gm = _grasp_model(key, scene, protocol)
  result = mujoco_c.run_pickup(gm, pose)
  return (key, grasp_id), result, gm.target_force, gm.mass


def _row(obj_name: str, material: Material, grasp_id: int, pose: np.ndarray, result, target_force: float, mass: float) -> dict:
  row = {
    "object": obj_name,
    "material": material.model.value,
    "young": material.young,
    "poisson": material.poisson,
    "density": material.density,
    "friction": material.friction,
    "grasp_id": int(grasp_id),
    **dict(zip(schema.POSE_COLUMNS, map(float, pose))),
    "status": result.status.value,
    "failure_reason": result.failure_reason,
    "pickup_success": result.pickup_success,
    "stress_max": result.stress_max,
    "deformation_max": result.deformation_max,
    "strain_energy": result.strain_energy,
    "linear_instability": np.nan,
    "angular_instability": np.nan,
    "deformation_controllability": np.nan,
    "target_force": target_force,
    "mass": mass,
    "pickup_slip": result.pickup_slip,
    "squeeze_time": result.squeeze_time,
    "sim_time": result.sim_time,
    "wall_time": result.wall_time,
    "solver_warnings": result.solver_warnings,
  }
  for name in schema.FEATURE_COLUMNS:
    row[name] = result.features.get(name, np.nan)
  for name, value in row.items():
    if isinstance(value, float) and not np.isfinite(value) and name in schema.METRIC_COLUMNS + schema.FEATURE_COLUMNS:
      row[name] = None  # stored as NaN/null: never a made-up number
  return row


def _arrays(result) -> dict[str, np.ndarray]:
  arrays = dict(result.arrays)
  arrays.update({k: np.asarray(v, dtype=np.float64) for k, v in result.per_finger.items()})
  arrays["gripper_distance_at_force"] = np.asarray(result.gripper_distance_at_force)
  arrays["gripper_force_at_force"] = np.asarray(result.gripper_force_at_force)
  return arrays


def evaluate(
  object: str | pathlib.Path = "prism",
  *,
  young: float | tuple[float, ...] = 2e5,
  material: Material = Material(),
  grasps: int | str | pathlib.Path | GraspSet = 4,
  tests: str | tuple = (Test.PICKUP,),
  out: str | pathlib.Path | None = None,
  seed: int = 0,
  jobs: int | None = None,
  scale: float = 1.0,
  protocol: ProtocolConfig = ProtocolConfig(),
  scene_config: SceneConfig = SceneConfig(),
  progress: bool = True,
) -> pd.DataFrame:
  """Evaluates grasps on an object for each Young's modulus and returns the results table.

  Args:
    object: primitive name or mesh path.
    young: Young's modulus or moduli [Pa] (each replaces ``material.young``).
    material: elastic model, Poisson ratio, density [kg/m³], friction, damping [s].
    grasps: number of antipodal samples, a grasp file (.h5/.npy/.csv) or a GraspSet (mesh frame).
    tests: tests to run (``"pickup"``).
    out: output directory (results.parquet, arrays/, run.json); a temporary one if None.
    seed: seeds the grasp sampler; the simulation itself is deterministic.
    jobs: worker processes (default: all CPU cores).
    scale: mesh file units to metres.
  Returns:
    One row per (E, grasp) with schema.TABLE_COLUMNS.
  """
  tests = parse_tests(tests)
  moduli = tuple(np.atleast_1d(np.asarray(young, dtype=np.float64)).tolist())
  materials = [dataclasses.replace(material, young=float(e)) for e in moduli]  # validates each E
  obj = load_object(object, scale=scale)
  grasp_set = grasp_candidates(obj, grasps=grasps, friction=material.friction, seed=seed)
  out_dir = pathlib.Path(out) if out is not None else pathlib.Path(tempfile.mkdtemp(prefix="mjdefgrasp-"))
  config = {
    "object": str(object),
    "materials": [dataclasses.asdict(m) for m in materials],
    "tests": [t.value for t in tests],
    "protocol": dataclasses.asdict(protocol),
    "scene": dataclasses.asdict(scene_config),
    "seed": seed,
    "poses": hashlib.sha256(np.ascontiguousarray(grasp_set.poses).tobytes()).hexdigest(),
    "mesh": hashlib.sha256(np.ascontiguousarray(obj.tet.nodes).tobytes()).hexdigest(),
  }
  config_hash = hashlib.sha256(json.dumps(config, sort_keys=True, default=_plain).encode()).hexdigest()
  store = ResultStore(out_dir, config_hash=config_hash)
  jobs = max(1, jobs or os.cpu_count() or 1)

  units, tasks, total = [], [], 0
  for mat in materials:
    unit = unit_name(obj.name, mat.young)
    units.append(unit)
    scene = build_scene(obj, mat, config=scene_config)
    finished = store.finished(unit)
    total += len(grasp_set)
    tasks += [(unit, scene, protocol, i, grasp_set.poses[i]) for i in range(len(grasp_set)) if i not in finished]
  by_unit = dict(zip(units, materials))
  for (unit, grasp_id), result, target_force, mass in _map(tasks, jobs, progress, desc=f"{obj.name} grasps", total=total):
    row = _row(obj.name, by_unit[unit], grasp_id, grasp_set.poses[grasp_id], result, target_force, mass)
    store.save_grasp(unit, grasp_id, row, _arrays(result))

  run_info = {
    "config": config,
    "versions": _versions(),
    "command": sys.argv,
    "objects": {
      obj.name: {
        "source": str(object),
        "scale": scale,
        "description": obj.description,
        "nodes": obj.tet.num_nodes,
        "elements": obj.tet.num_elements,
      }
    },
    "units": {unit: {"object": obj.name, "young": mat.young} for unit, mat in by_unit.items()},
  }
  return store.finalize(units, run_info=run_info, array_shapes=schema.ARRAY_SHAPES)


def _map(tasks, jobs, progress, *, desc, total):
  from tqdm import tqdm

  bar = tqdm(total=total, initial=total - len(tasks), desc=desc, unit="grasp", disable=not progress, file=sys.stderr)
  try:
    if jobs == 1 or len(tasks) <= 1:
      for task in tasks:
        yield _evaluate_grasp(task)
        bar.update()
    else:
      # Ordered results keep the output independent of scheduling; `spawn` avoids forking a
      # process that may hold OpenGL or Warp state.
      import multiprocessing

      with ProcessPoolExecutor(max_workers=min(jobs, len(tasks)), mp_context=multiprocessing.get_context("spawn")) as pool:
        for item in pool.map(_evaluate_grasp, tasks):
          yield item
          bar.update()
  finally:
    bar.close()
    _WORKER_MODELS.clear()


def _plain(value):
  if isinstance(value, enum.Enum):
    return value.value
  if isinstance(value, np.generic):
    return value.item()
  return str(value)


def _versions() -> dict:
  import mujoco

  from mjdefgrasp import __version__

  versions = {"mjdefgrasp": __version__, "mujoco": mujoco.__version__, "python": sys.version.split()[0], "platform": platform.platform()}
  for name in ("pytetwild", "trimesh", "coacd", "numpy", "mujoco_warp", "warp"):
    try:
      module = __import__(name)
      versions[name] = getattr(module, "__version__", "unknown")
    except ImportError:
      versions[name] = None
  return versions
