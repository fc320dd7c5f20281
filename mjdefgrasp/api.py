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
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor

import numpy as np
import pandas as pd

from mjdefgrasp.dataset import schema
from mjdefgrasp.dataset.store import ResultStore, unit_name
from mjdefgrasp.errors import InputError, notice
from mjdefgrasp.grasps.io import load_grasps
from mjdefgrasp.grasps import reach
from mjdefgrasp.grasps.pose import GraspSet
from mjdefgrasp.grasps.sampler import sample_antipodal
from mjdefgrasp.material import Material
from mjdefgrasp.mesh.source import ObjectGeometry, load_object
from mjdefgrasp.protocol.config import ProtocolConfig
from mjdefgrasp.protocol.directions import DIRECTIONS, NUM_DIRECTIONS
from mjdefgrasp.protocol.dynamic import DynamicConfig, DynamicTest
from mjdefgrasp.scene import rigid
from mjdefgrasp.scene.build import Scene, SceneConfig, build_scene, is_stiff
from mjdefgrasp.scene.load import NODE_MASS_MODEL
from mjdefgrasp.tetra.mesher import TetraConfig


class Test(enum.Enum):
  __test__ = False  # a test module that imports this enum would otherwise have pytest try to collect it
  PICKUP = "pickup"
  REORIENT = "reorient"
  LINEAR = "linear"
  ANGULAR = "angular"


ALL_TESTS = tuple(Test)
_DYNAMIC = {Test.REORIENT: DynamicTest.REORIENT, Test.LINEAR: DynamicTest.LINEAR, Test.ANGULAR: DynamicTest.ANGULAR}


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
  """The grasp set: a GraspSet as given, a grasp file, or `grasps` antipodal samples. A grasp
  file is user input: one whose grasps close on nothing (another frame or other units than the
  mesh) is refused; a GraspSet given in code is simulated as it is (a miss is no_contact)."""
  if isinstance(grasps, GraspSet):
    return grasps
  if isinstance(grasps, (str, pathlib.Path)):
    grasp_set = load_grasps(grasps)
    missed = np.flatnonzero(reach.misses(grasp_set.poses, obj.surface))
    if len(missed):
      listed = ", ".join(str(i) for i in missed[:5]) + (", ..." if len(missed) > 5 else "")
      raise InputError(
        f"grasp file {str(grasps)!r}: {len(missed)} of {len(grasp_set)} grasps have no part of {obj.name} between the "
        f"fingers (grasp {listed}); poses are hand origins in the object's mesh frame, in metres"
      )
    return grasp_set
  if int(grasps) < 1:
    raise InputError(f"--grasps must be at least 1, got {grasps}")
  if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
    raise InputError(f"--seed must be a whole number >= 0, got {seed!r}")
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
  """Phase 1 of a grasp: squeeze, pickup, and the forks its dynamic tests start from."""
  from mjdefgrasp.backends import mujoco_c

  key, scene, protocol, dynamic, tests, grasp_id, pose = task
  gm = _grasp_model(key, scene, protocol)
  result, acceleration_fork, reorient_fork = mujoco_c.run_grasp(
    gm,
    pose,
    pickup=Test.PICKUP in tests,
    acceleration_fork=Test.LINEAR in tests or Test.ANGULAR in tests,
    reorient_fork=Test.REORIENT in tests,
    dynamic=dynamic,
  )
  forks = {Test.LINEAR: acceleration_fork, Test.ANGULAR: acceleration_fork, Test.REORIENT: reorient_fork}
  return (key, grasp_id), result, {t: forks[t] for t in tests if t in _DYNAMIC}, gm.target_force, gm.mass


def _evaluate_direction(task):
  """Phase 2: one direction of one dynamic test, from the grasp's fork."""
  from mjdefgrasp.backends import mujoco_c

  key, scene, protocol, dynamic, grasp_id, test, fork, direction = task
  gm = _grasp_model(key, scene, protocol)
  return (key, grasp_id), test, mujoco_c.run_direction(gm, fork, _DYNAMIC[test], direction, dynamic=dynamic)


def _dynamic_outcome(tests, pickup_ok: dict, directions: dict, n_nodes: int, n_elements: int):
  """Columns and reference arrays of the dynamic tests of one grasp (NaN where a test did not run)."""
  columns = {"linear_instability": np.nan, "angular_instability": np.nan, "deformation_controllability": np.nan}
  arrays: dict[str, np.ndarray] = {}
  if any(t in _DYNAMIC for t in tests):
    arrays["directions"] = DIRECTIONS.copy()
  for test, column, name in ((Test.LINEAR, "linear_instability", "lin_acc"), (Test.ANGULAR, "angular_instability", "ang_acc")):
    if test not in tests:
      continue
    runs = directions.get(test, {})
    fail = np.full(NUM_DIRECTIONS, np.nan)
    timed_out = np.zeros(NUM_DIRECTIONS)
    for k, run in runs.items():
      fail[k] = run.failure_acceleration
      timed_out[k] = float(run.timed_out)
    arrays[f"{name}_fail_accs"] = fail
    arrays[f"{name}_timed_out"] = timed_out
    if pickup_ok.get(test) and np.all(np.isfinite(fail)):
      columns[column] = float(fail.mean())
  if Test.REORIENT in tests:
    runs = directions.get(Test.REORIENT, {})
    meshes = np.full((NUM_DIRECTIONS, 4, n_nodes, 3), np.nan)
    stresses = np.full((NUM_DIRECTIONS, 4, n_elements), np.nan)
    deformation = np.full((NUM_DIRECTIONS, 4), np.nan)
    for k, run in runs.items():
      meshes[k], stresses[k], deformation[k] = run.positions, run.stresses, run.deformation
    arrays["reorientation_meshes"] = meshes
    arrays["reorientation_stresses"] = stresses
    # a diverged direction's later angles are unknown, so a maximum over the rest would be biased low
    sound = not any(run.diverged for run in runs.values())
    if pickup_ok.get(Test.REORIENT) and sound and np.any(np.isfinite(deformation)):
      columns["deformation_controllability"] = float(np.nanmax(deformation))
  return columns, arrays


def _direction_times(directions: dict) -> tuple[float, float]:
  """(simulated [s], wall [s]) of a grasp's dynamic-test runs, {test: {direction: DirectionResult}}."""
  runs = [run for per_test in directions.values() for run in per_test.values()]
  return float(sum(r.sim_time for r in runs)), float(sum(r.wall_time for r in runs))


def _divergences(directions: dict) -> list[str]:
  """Why each diverged dynamic-test direction failed, named by test and direction (their
  metrics are NaN; the grasp's pickup results stand)."""
  return [
    f"{run.test.value} direction {k}: {run.failure_reason}"
    for per_test in directions.values()
    for k, run in sorted(per_test.items())
    if run.diverged
  ]


def _row(
  obj_name: str, material: Material, grasp_id: int, pose: np.ndarray, result, target_force: float, mass: float,
  dynamic_columns: dict, directions: dict | None = None,
) -> dict:
  """One results row; directions ({test: {direction: DirectionResult}}) add their simulated and
  wall time to the grasp's sim_time and wall_time (every test of the grasp)."""
  extra_sim, extra_wall = _direction_times(directions or {})
  reasons = [result.failure_reason] if result.failure_reason else []
  reasons += _divergences(directions or {})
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
    "failure_reason": "; ".join(reasons),
    "pickup_success": result.pickup_success,
    "stress_max": result.stress_max,
    "deformation_max": result.deformation_max,
    "strain_energy": result.strain_energy,
    **dynamic_columns,
    "target_force": target_force,
    "mass": mass,
    "pickup_slip": result.pickup_slip,
    "squeeze_time": result.squeeze_time,
    "sim_time": result.sim_time + extra_sim,
    "wall_time": result.wall_time + extra_wall,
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


SCENE = "scene"  # a Warp solver option given as this keeps the scene's setting, as MuJoCo C runs it


@dataclasses.dataclass(frozen=True, kw_only=True)
class WarpSolve:
  """One Warp battery's constraint solve; each None keeps the scene's setting (SceneConfig:
  tolerance 1e-6, cap 1,000, CG below newton_min_young and Newton from there on).

  Attributes:
    tolerance: solver tolerance [-].
    iterations: iteration cap [-] of the constraint and M+K solves; a batch iterates until its
      slowest world stops, so the cap bounds every step's cost.
    solver: "cg" or "newton".
  """

  tolerance: float | None = None
  iterations: int | None = None
  solver: str | None = None


# The soft units' solve on Warp where a run gives no tolerance or cap. On the GPU the prism's 50
# grasps at each of 2e4, 2e5 and 2e6 Pa, in one shared batch at the scene's 1 ms step, kept
# MuJoCo C's pickup_success (C at the scene's settings) for 98 % of the 150, median relative
# difference 1.60 % (README, On a GPU); the scene's tolerance 1e-6 is costly in float32. Stiff
# units keep the scene's solve: there the cap also bounds the M+K solve, and CG at cap 50 ran the
# prism's grasps away at 2e9 Pa.
SOFT_WARP_SOLVE = WarpSolve(tolerance=1e-4, iterations=50)


def warp_solve(tolerance: float | str | None, iterations: int | str | None, solver: str | None, *,
               stiff: bool) -> WarpSolve:
  """The solve of a Warp battery of soft or `stiff` units (scene.build.is_stiff) from evaluate's
  options, as check_warp_options passed them: a value given is used, SCENE keeps the scene's,
  and None takes SOFT_WARP_SOLVE's for soft units and the scene's for stiff ones."""

  def pick(given, soft_default):
    if given == SCENE or (given is None and stiff):
      return None
    return soft_default if given is None else given

  return WarpSolve(tolerance=pick(tolerance, SOFT_WARP_SOLVE.tolerance),
                   iterations=pick(iterations, SOFT_WARP_SOLVE.iterations),
                   solver=pick(solver, SOFT_WARP_SOLVE.solver))


def soft_solve_defaults(tolerance: float | str | None, iterations: int | str | None, solver: str | None) -> dict:
  """The SOFT_WARP_SOLVE settings a soft unit takes because these options were not given (None),
  by name: what a run's and a study's hash record, since before SOFT_WARP_SOLVE such a run
  simulated the scene's solve."""
  given = {"tolerance": tolerance, "iterations": iterations, "solver": solver}
  return {key: value for key, value in dataclasses.asdict(SOFT_WARP_SOLVE).items()
          if value is not None and given[key] is None}


def check_warp_options(tolerance: float | str | None, iterations: int | str | None, solver: str | None, *,
                       prefix: str = "--warp-") -> str | None:
  """Raises InputError for a Warp solver setting that makes no sense; returns the solver's name.

  tolerance: [-], > 0; iterations: cap [-], >= 1; solver: "cg" or "newton". SCENE ("scene"): the
  scene's; None: evaluate's default (warp_solve). prefix names the settings in the message
  ("--warp-" for the CLI, "warp." for a study file).
  """
  if tolerance not in (None, SCENE) and (isinstance(tolerance, bool) or not isinstance(tolerance, (int, float))
                                         or not 0 < tolerance < float("inf")):
    raise InputError(f"{prefix}tolerance must be a finite number > 0 or 'scene', got {tolerance!r}")
  if iterations not in (None, SCENE) and (isinstance(iterations, bool) or not isinstance(iterations, int) or iterations < 1):
    raise InputError(f"{prefix}iterations must be a whole number >= 1 or 'scene', got {iterations!r}")
  if solver is None or solver == SCENE:
    return solver
  from mjdefgrasp.backends import warp as warp_backend

  return warp_backend.SolverMethod.parse(solver, option=f"{prefix}solver").value


def _notice_short_stiff_solve(
  materials: list[Material], scene_config: SceneConfig, iterations: int | None, solver: str | None,
) -> None:
  """A notice when a stiff modulus (E >= newton_min_young) gets a Warp cap below the scene's or CG:
  the cap also bounds the discrete integrator's M+K solve, which a stiff object needs converged.
  solver: as check_warp_options returns it (a SolverMethod value or None)."""
  from mjdefgrasp.backends import warp as warp_backend

  stiff = [m.young for m in materials if m.young >= scene_config.newton_min_young]
  below = [text for text, given in (
    (f"iteration cap {iterations} < {scene_config.iterations}", iterations is not None and iterations < scene_config.iterations),
    ("CG instead of Newton", solver == warp_backend.SolverMethod.CG.value),
  ) if given]
  if stiff and below:
    notice(f"at E = {stiff[0]:g} Pa the Warp settings ({', '.join(below)}) fall short of the scene's: on the GPU at"
           " 2e9 Pa, CG matched MuJoCo C's pickup_success for at most 86 % of the prism's 50 grasps, even at"
           " tolerance 1e-6 and cap 1,000 (goal 95 %; README); --backend auto runs such moduli on MuJoCo C")


def evaluate(
  object: str | pathlib.Path = "prism",
  *,
  young: float | tuple[float, ...] = 2e5,
  material: Material = Material(),
  grasps: int | str | pathlib.Path | GraspSet = 4,
  tests: str | tuple = ALL_TESTS,
  out: str | pathlib.Path | None = None,
  seed: int = 0,
  jobs: int | None = None,
  scale: float = 1.0,
  element_size: float | None = None,
  protocol: ProtocolConfig = ProtocolConfig(),
  dynamic: DynamicConfig = DynamicConfig(),
  scene_config: SceneConfig = SceneConfig(),
  backend: str = "mujoco",
  device: str = "cuda",
  warp_tolerance: float | str | None = None,
  warp_iterations: int | str | None = None,
  warp_solver: str | None = None,
  warp_shared_moduli: bool = True,
  progress: bool = True,
) -> pd.DataFrame:
  """Evaluates grasps on an object for each Young's modulus and returns the results table.

  Args:
    object: primitive name or mesh path.
    young: Young's modulus or moduli [Pa] (each replaces ``material.young``).
    material: elastic model, Poisson ratio, density [kg/m³], friction, damping [s].
    grasps: number of antipodal samples, a grasp file (.h5/.npy/.csv) or a GraspSet (mesh frame).
    tests: tests to run: "pickup,reorient,linear,angular" (all by default) or a tuple of Test.
    out: output directory (results.parquet, arrays/, run.json); a temporary one if None.
    seed: seeds the grasp sampler; the simulation itself is deterministic.
    jobs: worker processes (default: all CPU cores).
    scale: mesh file units to metres.
    element_size: target tetrahedron edge [m] (None: the mesher's default; primitives then use
      their shipped meshes).
    backend: "mujoco" (MuJoCo C, grasps over processes), "warp" (MuJoCo Warp: every grasp of an
      (object, E) as worlds of one batch, then every grasp × direction of each dynamic test as
      one batch) or "auto" (Warp when a CUDA device exists, for the soft moduli: a unit in the stiff
      regime, scene.build.is_stiff, E >= SceneConfig.newton_min_young or rigid, runs on MuJoCo C,
      where Warp's float32 CG did not hold C's pickups and its Newton is 20-30 x slower per
      world-step than CG; the README's 2e9 Pa figures).
    device: Warp device, "cuda" or "cpu".
    warp_tolerance: constraint-solver tolerance [-] of the Warp model; "scene": the scene's, as on
      MuJoCo C (1e-6); None: SOFT_WARP_SOLVE's (1e-4) for soft units, the scene's for stiff ones.
      Float32 contact solves are costly to push to 1e-6; see the README's figures.
    warp_iterations: iteration cap [-] of the Warp model's solvers; "scene": the scene's (1,000);
      None: SOFT_WARP_SOLVE's (50) for soft units, the scene's for stiff ones. A batch iterates
      until its slowest world stops, so one world at the cap sets every world's step cost; the
      steps that reach it are counted per world (solver_warnings).
    warp_solver: constraint solver of the Warp model, "cg" or "newton" (None or "scene": the
      scene's, as on MuJoCo C: CG below SceneConfig.newton_min_young, 1e8 Pa, Newton from there
      on). Both minimize the same convex problem; Newton takes far fewer iterations.
    warp_shared_moduli: on Warp, the soft moduli's grasps as worlds of one batch per phase, each
      unit's worlds scaled to its modulus (backends.warp_moduli: exact in exact arithmetic);
      False: one battery per modulus, side by side.
  Returns:
    One row per (E, grasp) with schema.TABLE_COLUMNS.
  """
  tests = parse_tests(tests)
  moduli = tuple(np.atleast_1d(np.asarray(young, dtype=np.float64)).tolist())
  repeated = sorted({e for e in moduli if moduli.count(e) > 1})
  if repeated:  # one (object, E) unit each: a repeat would write the same rows twice
    raise InputError(f"Young's modulus {repeated[0]:g} Pa is given more than once")
  materials = [dataclasses.replace(material, young=float(e)) for e in moduli]  # validates each E
  on_warp = unit_backends(backend, tests, materials, scene_config) == "warp"
  backend = "warp" if on_warp.any() else "mujoco"
  warp_materials = [m for m, w in zip(materials, on_warp) if w]
  # a mixed call's units on MuJoCo C (only "auto" splits a call)
  on_c = [m for m, w in zip(materials, on_warp) if not w] if backend == "warp" else []
  if backend == "warp":  # refused before anything is written: a rigid object, no GPU
    from mjdefgrasp.backends import warp as warp_backend

    warp_backend.require_deformable(material)
    device = warp_backend.resolve_device(device)
  warp_solver = check_warp_options(warp_tolerance, warp_iterations, warp_solver)
  if on_c:
    notice(f"--backend auto: E = {', '.join(f'{m.young:g}' for m in on_c)} Pa run on MuJoCo C (stiff, E >= {scene_config.newton_min_young:g} Pa:"
           " Warp's CG did not hold MuJoCo C's pickups there, its Newton is 20-30 x slower; --backend warp keeps them on the GPU)")
  unused = [name for name, value in (("tolerance", warp_tolerance), ("iterations", warp_iterations),
                                      ("solver", warp_solver)) if value is not None and backend != "warp"]
  if unused:
    notice(f"the Warp solver settings ({', '.join(unused)}) are not used: this run is on MuJoCo C")
  warp_stiff = [is_stiff(m, scene_config) for m in warp_materials]
  if backend == "warp":
    stiff_solve = warp_solve(warp_tolerance, warp_iterations, warp_solver, stiff=True)
    _notice_short_stiff_solve(warp_materials, scene_config, stiff_solve.iterations, stiff_solve.solver)
  obj = load_object(object, scale=scale, tetra=TetraConfig(element_size=element_size))
  for text in obj.notices:
    notice(text)
  grasp_set = grasp_candidates(obj, grasps=grasps, friction=material.friction, seed=seed)
  out_dir = pathlib.Path(out) if out is not None else pathlib.Path(tempfile.mkdtemp(prefix="mjdefgrasp-"))
  config = {
    "object": str(object),
    "materials": [dataclasses.asdict(m) for m in materials],
    "tests": [t.value for t in tests],
    "protocol": dataclasses.asdict(protocol),
    "dynamic": dataclasses.asdict(dynamic),
    "scene": dataclasses.asdict(scene_config),
    "seed": seed,
    "backend": backend,
    "poses": hashlib.sha256(np.ascontiguousarray(grasp_set.poses).tobytes()).hexdigest(),
    "mesh": hashlib.sha256(np.ascontiguousarray(obj.tet.nodes).tobytes()).hexdigest(),
    "node_mass": NODE_MASS_MODEL,
  }
  if on_c:  # only for a mixed run, so earlier runs' hashes still resume
    config["mujoco_units"] = [m.young for m in on_c]
  warp_groups = warp_unit_groups(
    [unit_name(obj.name, m.young) for m in warp_materials], warp_materials, scene_config, shared=warp_shared_moduli,
  )
  if any(len(group) > 1 for group in warp_groups):  # only then, so earlier runs' hashes still resume
    config["warp_shared_moduli"] = [len(group) for group in warp_groups]
  if backend == "warp":
    from mjdefgrasp.backends import warp as warp_backend

    config["warp_settings"] = warp_backend.hashed_settings()
    # each option only when given a value, so earlier runs' hashes still resume ("scene" is how
    # every run without options was simulated before SOFT_WARP_SOLVE)
    options = {"warp_tolerance": warp_tolerance, "warp_iterations": warp_iterations, "warp_solver": warp_solver}
    config.update({key: value for key, value in options.items() if value not in (None, SCENE)})
    soft_defaults = soft_solve_defaults(warp_tolerance, warp_iterations, warp_solver)
    if soft_defaults and not all(warp_stiff):
      config["warp_soft_solve"] = soft_defaults
  config_hash = hashlib.sha256(json.dumps(config, sort_keys=True, default=_plain).encode()).hexdigest()
  store = ResultStore(out_dir, config_hash=config_hash)
  jobs = max(1, jobs or os.cpu_count() or 1)

  units, tasks, total = [], [], 0
  scenes, warp_units = {}, set()
  for mat, warp_unit in zip(materials, on_warp):
    unit = unit_name(obj.name, mat.young)
    units.append(unit)
    if warp_unit:
      warp_units.add(unit)
    scenes[unit] = build_scene(obj, mat, config=scene_config)
    finished = store.finished(unit)
    total += len(grasp_set)
    tasks += [(unit, i) for i in range(len(grasp_set)) if i not in finished]
  by_unit = dict(zip(units, materials))
  n_nodes, n_elements = obj.tet.num_nodes, obj.tet.num_elements

  if backend == "warp":
    _evaluate_on_warp(
      [t for t in tasks if t[0] in warp_units], scenes, grasp_set, by_unit, obj.name, protocol, dynamic, tests, device,
      store, progress, total, n_nodes, n_elements, groups=warp_groups,
      solves={unit_name(obj.name, m.young): warp_solve(warp_tolerance, warp_iterations, warp_solver, stiff=stiff)
              for m, stiff in zip(warp_materials, warp_stiff)},
    )
    tasks = [t for t in tasks if t[0] not in warp_units]
  with _Executor(jobs) as executor, _progress(total, total - len(tasks), progress, f"{obj.name} grasps") as bar:
    # Grasps go in chunks of `jobs`: phase 1 (squeeze, pickup, forks) for the chunk, then phase 2
    # (every direction of every dynamic test) spread over all workers; a grasp is saved once all
    # of it is done, so a killed run loses at most one chunk.
    for chunk in range(0, len(tasks), jobs):
      batch = tasks[chunk : chunk + jobs]
      phase1 = executor.map(
        _evaluate_grasp,
        [(u, scenes[u], protocol, dynamic, tests, i, grasp_set.poses[i]) for u, i in batch],
      )
      first = {item[0]: item for item in phase1}
      direction_tasks = [
        (u, scenes[u], protocol, dynamic, i, test, fork, k)
        for (u, i), (_, _, forks, _, _) in first.items()
        for test, fork in forks.items()
        if fork is not None
        for k in range(NUM_DIRECTIONS)
      ]
      directions: dict = {}
      for key, test, run in executor.map(_evaluate_direction, direction_tasks):
        directions.setdefault(key, {}).setdefault(test, {})[run.direction] = run
      for key, result, forks, target_force, mass in first.values():
        unit, grasp_id = key
        columns, dynamic_arrays = _dynamic_outcome(
          tests, {t: f is not None for t, f in forks.items()}, directions.get(key, {}), n_nodes, n_elements
        )
        row = _row(
          obj.name, by_unit[unit], grasp_id, grasp_set.poses[grasp_id], result, target_force, mass, columns,
          directions.get(key, {}),
        )
        store.save_grasp(unit, grasp_id, row, {**_arrays(result), **dynamic_arrays})
        bar.update()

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
    "units": {unit: {"object": obj.name, "young": mat.young, "backend": "warp" if unit in warp_units else "mujoco"}
              for unit, mat in by_unit.items()},
  }
  if warp_units:  # provenance only: the forms change float32 summation order, not what a run hashes as
    from mjdefgrasp.backends import warp_efm

    run_info["warp_efm"] = warp_efm.installed()
  return store.finalize(units, run_info=run_info, array_shapes=schema.ARRAY_SHAPES)


def unit_backends(
  backend: str, tests: tuple[Test, ...], materials: list[Material], scene_config: SceneConfig,
) -> np.ndarray:
  """The backend of each (object, E) unit, "mujoco" or "warp", shape (len(materials),): as
  resolve_backend, except that "auto" keeps the stiff units (scene.build.is_stiff) on MuJoCo C."""
  resolved = resolve_backend(backend, tests)
  auto = backend.strip().lower() == "auto"
  return np.array(["mujoco" if resolved == "mujoco" or (auto and is_stiff(m, scene_config)) else "warp"
                   for m in materials])


def resolve_backend(backend: str, tests: tuple[Test, ...]) -> str:
  """"mujoco" or "warp" for the requested backend name ("auto": Warp when a CUDA device exists)."""
  from mjdefgrasp.backends import warp as warp_backend

  name = backend.strip().lower()
  if name not in ("mujoco", "warp", "auto"):
    raise InputError(f"unknown backend {backend!r}; choose mujoco, warp or auto")
  if name == "auto":
    return "warp" if warp_backend.cuda_available() else "mujoco"
  return name


# Pickup-test columns; blanked when the pickup test was not asked for (the Warp battery always
# simulates the whole hold, the C backend stops at the fork), so both backends write the same row.
_PICKUP_METRICS = ("pickup_success", "stress_max", "deformation_max", "strain_energy", "pickup_slip")
_PICKUP_ARRAYS = ("positions_under_gravity", "stresses_under_gravity", "se_under_gravity", "gripper_positions_under_gravity")


def warp_unit_groups(units: Sequence[str], materials: Sequence[Material], scene_config: SceneConfig, *, shared: bool) -> list[list[str]]:
  """The units whose grasps share each MuJoCo Warp batch (backends.warp_moduli): with `shared`,
  every soft unit in one group and each stiff one (scene.build.is_stiff: the scene runs Newton
  there, which a batch cannot mix with CG) in one of its own; else one unit per group."""
  stiff = [is_stiff(m, scene_config) for m in materials]
  soft = [u for u, s in zip(units, stiff) if not s]
  if not shared or not soft:
    return [[u] for u in units]
  return [soft] + [[u] for u, s in zip(units, stiff) if s]


def _evaluate_on_warp(
  tasks, scenes, grasp_set, by_unit, obj_name, protocol, dynamic, tests, device, store, progress, total, n_nodes,
  n_elements, *, groups: list[list[str]], solves: dict[str, WarpSolve],
) -> None:
  """Every pending grasp of a group of units (warp_unit_groups: the soft moduli of the object) as
  one batch of worlds on MuJoCo Warp, each unit's worlds scaled to its modulus (backends.
  warp_moduli), then each dynamic test's grasps × 16 directions as one batch (backends.
  warp_dynamic.battery_steps). The groups' batteries run side by side (warp.run_concurrently):
  one battery's batches of 50 to a few hundred worlds leave a large card mostly idle. Each
  group's grasps are saved as its battery ends, so a killed run keeps the groups that finished.
  device: as evaluate resolved it (warp.resolve_device); solves: each unit's (warp_solve; one
  group's units share theirs, all soft or one stiff unit)."""
  from mjdefgrasp.backends import warp as warp_backend
  from mjdefgrasp.backends import warp_dynamic
  from mjdefgrasp.backends import warp_moduli

  pending = list(dict.fromkeys(u for u, _ in tasks))
  ids = {unit: [i for u, i in tasks if u == unit] for unit in pending}
  groups = [[u for u in group if u in ids] for group in groups]
  groups = [group for group in groups if group]
  prepared = {unit: warp_backend.prepare(scenes[unit], protocol) for unit in pending}
  # world w of group k's batch: grasp grasp_ids[k][w] of unit world_units[k][w]
  world_units = [[u for u in group for _ in ids[u]] for group in groups]
  grasp_ids = [[i for u in group for i in ids[u]] for group in groups]
  batteries = [
    warp_dynamic.battery_steps(
      warp_moduli.Members.stacked([prepared[u] for u in group], [len(ids[u]) for u in group]) if len(group) > 1
      else prepared[group[0]],
      grasp_set.poses[grasp_ids[k]], protocol, tests=frozenset(t.value for t in tests), dynamic=dynamic,
      device=device, **dataclasses.asdict(solves[group[0]]),
      progress=progress and len(groups) == 1,  # the batches' bars of concurrent groups would interleave
    )
    for k, group in enumerate(groups)
  ]
  with _progress(total, total - len(tasks), progress, f"{obj_name} grasps (warp, {device})") as bar:

    def save(k: int, battery) -> None:
      results, runs, _ = battery
      for j, (unit, grasp_id, result) in enumerate(zip(world_units[k], grasp_ids[k], results)):
        if Test.PICKUP not in tests:
          for name in _PICKUP_METRICS:
            setattr(result, name, np.nan)
          for name in _PICKUP_ARRAYS:
            result.arrays.pop(name, None)
        dynamic_tests = [t for t in tests if t in _DYNAMIC]
        directions = {t: runs[(j, t.value)] for t in dynamic_tests if (j, t.value) in runs}
        columns, arrays = _dynamic_outcome(
          tests, {t: (j, t.value) in runs for t in dynamic_tests}, directions, n_nodes, n_elements,
        )
        row = _row(
          obj_name, by_unit[unit], grasp_id, grasp_set.poses[grasp_id], result, prepared[unit].grasp.target_force,
          prepared[unit].grasp.mass, columns, directions,
        )
        store.save_grasp(unit, grasp_id, row, {**_arrays(result), **arrays})
        bar.update()

    warp_backend.run_concurrently(batteries, device=device, on_done=save)


class _Executor:
  """map() in this process (jobs = 1) or over a pool of spawned worker processes."""

  def __init__(self, jobs: int):
    self.jobs = jobs
    self.pool = None

  def __enter__(self):
    if self.jobs > 1:
      import multiprocessing

      # `spawn`: never fork a process that may hold OpenGL or Warp state.
      self.pool = ProcessPoolExecutor(max_workers=self.jobs, mp_context=multiprocessing.get_context("spawn"))
    return self

  def map(self, fn, items):
    items = list(items)
    if self.pool is None or len(items) <= 1:
      return [fn(item) for item in items]
    return list(self.pool.map(fn, items))

  def __exit__(self, *exc):
    if self.pool is not None:
      self.pool.shutdown(cancel_futures=True)
    _WORKER_MODELS.clear()
    return False


def _progress(total: int, done: int, enabled: bool, desc: str):
  from tqdm import tqdm

  return tqdm(total=total, initial=done, desc=desc, unit="grasp", disable=not enabled, file=sys.stderr)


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
