"""A synthetic results directory in the exact ``mjdefgrasp eval`` layout, for tests and demos.

Grasps come from above on a primitive, the closing axis near the object's narrowest horizontal
axis. Each pad dents the surface with a Gaussian displacement bump whose depth is half the
grasp's squeeze distance, so node positions, element stresses (the material model's von Mises)
and the table's stress, deformation and strain-energy metrics agree with one another. The dynamic
metrics are smooth functions of the features plus noise. Not physics: a fixture.
"""

from __future__ import annotations

import dataclasses
import json
import pathlib
from typing import Sequence

import h5py
import numpy as np
import pandas as pd

from mjdefgrasp.analysis import directions as directions_mod
from mjdefgrasp.analysis.results import ARRAYS_DIR, RUN_FILE, TABLE_FILE, array_file_name
from mjdefgrasp.dataset import schema
from mjdefgrasp.hand.geometry import FRANKA
from mjdefgrasp.material import ElasticModel, Material
from mjdefgrasp.mesh.source import load_object
from mjdefgrasp.metrics.stress import stress_summary
from mjdefgrasp.scene.build import SceneConfig, object_offset

GRAVITY = 9.81  # [m/s²]
REORIENTATION_ANGLES = np.pi * np.array([0.25, 0.5, 0.75, 1.0])  # [rad]


@dataclasses.dataclass(frozen=True, kw_only=True)
class SyntheticConfig:
  """Attributes:
    object_name: a primitive name (its shipped tetrahedral mesh is used).
    moduli: Young's moduli [Pa], one array file each.
    num_grasps: grasps per modulus.
    seed: random seed.
    material_model: elastic model for the stresses.
    dent_radius: standard deviation of the Gaussian dent under a pad [m].
    max_squeeze: largest squeeze distance, at the softest modulus [m].
    sag: downward displacement of the whole object under gravity [m].
    failure_cap: linear acceleration cap [m/s²] (angular: cap / angular_arm [rad/s²]).
    angular_arm: [m].
    noise: relative noise on the dynamic metrics [-].
    with_reorientation: write the (N, D, 4, n, 3) reorientation arrays (the largest by far).
  """

  object_name: str = "prism"
  moduli: tuple[float, ...] = (2e5, 2e6)
  num_grasps: int = 40
  seed: int = 0
  material_model: ElasticModel = ElasticModel.STVK
  dent_radius: float = 0.008
  max_squeeze: float = 0.004
  sag: float = 0.0005
  failure_cap: float = 50.0
  angular_arm: float = 0.04
  noise: float = 0.05
  with_reorientation: bool = True


def _quat_from_matrix(r: np.ndarray) -> np.ndarray:
  """(w, x, y, z) of a rotation matrix (3, 3), w ≥ 0."""
  w = np.sqrt(max(0.0, 1.0 + np.trace(r))) / 2.0
  if w > 1e-6:
    q = np.array([w, (r[2, 1] - r[1, 2]) / (4 * w), (r[0, 2] - r[2, 0]) / (4 * w), (r[1, 0] - r[0, 1]) / (4 * w)])
  else:  # rotation by π: take the largest diagonal axis
    i = int(np.argmax(np.diag(r)))
    axis = np.sqrt(np.maximum(0.0, (np.diag(r) + 1.0) / 2.0))
    axis[(i + 1) % 3] *= np.sign(r[i, (i + 1) % 3] + r[(i + 1) % 3, i]) or 1.0
    axis[(i + 2) % 3] *= np.sign(r[i, (i + 2) % 3] + r[(i + 2) % 3, i]) or 1.0
    q = np.array([0.0, *axis])
  return q / np.linalg.norm(q)


def _rotation(axis: np.ndarray, angle: float) -> np.ndarray:
  axis = axis / np.linalg.norm(axis)
  k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
  return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k


def _grasp_frames(nodes: np.ndarray, num: int, rng: np.random.Generator):
  """Grasp centres (num, 3) and hand rotations (num, 3, 3) in the mesh frame, from above."""
  lo, hi = nodes.min(axis=0), nodes.max(axis=0)
  size = hi - lo
  narrow = 0 if size[0] < size[1] else 1
  long_axis = 1 - narrow
  centres = np.empty((num, 3))
  centres[:, long_axis] = lo[long_axis] + size[long_axis] * rng.uniform(0.15, 0.85, num)
  centres[:, narrow] = 0.5 * (lo[narrow] + hi[narrow])
  centres[:, 2] = lo[2] + size[2] * rng.uniform(0.45, 0.8, num)
  rotations = np.empty((num, 3, 3))
  for i in range(num):
    yaw = rng.uniform(-0.35, 0.35)  # [rad] tilt of the closing axis off the narrow axis
    closing = _rotation(np.array([0.0, 0.0, 1.0]), yaw) @ np.eye(3)[narrow]
    approach = np.array([0.0, 0.0, -1.0])
    width = np.cross(approach, closing)
    rotations[i] = np.column_stack([closing, width, approach])
  return centres, rotations


def _pad_points(nodes: np.ndarray, centre: np.ndarray, closing: np.ndarray) -> np.ndarray:
  """Where each pad touches: the extreme nodes along ±closing near the grasp centre, shape (2, 3)."""
  rel = nodes - centre
  lateral = np.linalg.norm(rel - np.outer(rel @ closing, closing), axis=1)
  near = lateral <= np.quantile(lateral, 0.1)
  points = []
  for sign in (1.0, -1.0):
    along = sign * (rel[near] @ closing)
    points.append(nodes[near][np.argmax(along)])
  return np.array(points)


def _dent(nodes: np.ndarray, pads: np.ndarray, closing: np.ndarray, depth: float, radius: float) -> np.ndarray:
  """Displacement (n, 3) of two Gaussian dents pushing inward at the pads."""
  u = np.zeros_like(nodes)
  for pad, sign in zip(pads, (1.0, -1.0)):
    weight = np.exp(-np.sum((nodes - pad) ** 2, axis=1) / (2.0 * radius**2))
    u -= sign * depth * weight[:, None] * closing
  return u


def synthetic_features(num: int, rng: np.random.Generator) -> pd.DataFrame:
  """Plausible values of the 7 grasp features (SI units), shape (num, 7)."""
  return pd.DataFrame({
    "pure_dist": rng.uniform(0.0, 0.05, num),
    "perp_dist": rng.uniform(0.0, 0.04, num),
    "num_contacts": rng.integers(2, 40, num).astype(float),
    "edge_dist": rng.uniform(0.0, 0.02, num),
    "squeeze_dist": rng.uniform(0.0005, 0.01, num),
    "gripper_sep": rng.uniform(0.02, 0.05, num),
    "grav_align": rng.uniform(0.0, np.pi / 2, num),
  })[list(schema.FEATURE_COLUMNS)]


def write_synthetic_results(path: str | pathlib.Path, config: SyntheticConfig = SyntheticConfig()) -> pathlib.Path:
  """Writes results.parquet, arrays/<object>_E<E>.h5 and run.json under `path`; returns it."""
  path = pathlib.Path(path)
  (path / ARRAYS_DIR).mkdir(parents=True, exist_ok=True)
  rng = np.random.default_rng(config.seed)
  obj = load_object(config.object_name)
  nodes = obj.tet.nodes
  offset = object_offset(obj, SceneConfig())
  directions = directions_mod.protocol_directions()
  num, num_dir = config.num_grasps, len(directions)
  rows = []
  softest = min(config.moduli)
  for young in config.moduli:
    material = Material(model=config.material_model, young=young)
    mass = material.density * obj.tet.volume
    target_force = 1.3 * mass * GRAVITY / material.friction
    centres, rotations = _grasp_frames(nodes, num, rng)
    features = synthetic_features(num, rng)
    # Softer objects squeeze further: depth ∝ (E_min / E)^(1/3), a mild dependence.
    squeeze = config.max_squeeze * rng.uniform(0.3, 1.0, num) * (softest / young) ** (1.0 / 3.0)
    features["squeeze_dist"] = squeeze
    pre = np.repeat((nodes + offset)[None], num, axis=0)
    at_force = np.empty_like(pre)
    pads_all = np.empty((num, 2, 3))
    for i in range(num):
      closing = rotations[i][:, 0]
      pads = _pad_points(nodes, centres[i], closing)
      pads_all[i] = pads
      at_force[i] = pre[i] + _dent(nodes, pads, closing, 0.5 * squeeze[i], config.dent_radius)
      features.loc[i, "gripper_sep"] = float(np.dot(pads[0] - pads[1], closing)) - squeeze[i]
    under_gravity = at_force + np.array([0.0, 0.0, -config.sag])
    stress_pre = stress_summary(material, obj.tet, pre)
    stress_force = stress_summary(material, obj.tet, at_force)
    stress_gravity = stress_summary(material, obj.tet, under_gravity)
    deformation = np.linalg.norm(under_gravity - pre - (under_gravity - pre).mean(axis=1, keepdims=True), axis=2).max(axis=1)

    perp = features["perp_dist"].to_numpy()
    pure = features["pure_dist"].to_numpy()
    noise = lambda: 1.0 + config.noise * rng.standard_normal(num)  # noqa: E731
    lin = np.clip(config.failure_cap / (1.0 + np.exp((perp - 0.02) / 0.004)) * noise(), 0.0, config.failure_cap)
    ang_cap = config.failure_cap / config.angular_arm
    ang = np.clip(ang_cap / (1.0 + np.exp((pure - 0.025) / 0.005)) * noise(), 0.0, ang_cap)
    lin_dir = np.clip(lin[:, None] * (1.0 + 0.1 * rng.standard_normal((num, num_dir))), 0.0, config.failure_cap)
    ang_dir = np.clip(ang[:, None] * (1.0 + 0.1 * rng.standard_normal((num, num_dir))), 0.0, ang_cap)
    success = features["perp_dist"].to_numpy() < 0.032
    controllability = deformation * (1.0 + features["grav_align"].to_numpy()) * noise()

    status = np.where(success, schema.GraspStatus.OK.value, schema.GraspStatus.DROPPED.value).astype(object)
    no_contact = rng.choice(num, size=max(1, num // 20), replace=False)
    status[no_contact] = schema.GraspStatus.NO_CONTACT.value

    com = (nodes + offset).mean(axis=0)
    reorientation = np.empty((num, num_dir, 4, len(nodes), 3), dtype=np.float32) if config.with_reorientation else None
    if reorientation is not None:
      for d, direction in enumerate(directions):
        for k, angle in enumerate(REORIENTATION_ANGLES):
          r = _rotation(direction, angle)
          reorientation[:, d, k] = (under_gravity - com) @ r.T + com

    for i in range(num):
      pose = np.concatenate([centres[i] - FRANKA.pad_centre_z * rotations[i][:, 2], _quat_from_matrix(rotations[i])])
      ran = status[i] != schema.GraspStatus.NO_CONTACT.value
      picked = status[i] == schema.GraspStatus.OK.value
      nan = np.nan
      row = {
        "object": config.object_name, "material": material.model.value, "young": young,
        "poisson": material.poisson, "density": material.density, "friction": material.friction,
        "grasp_id": i, **dict(zip(schema.POSE_COLUMNS, pose)),
        "status": status[i], "failure_reason": "" if ran else "fingers closed without contact",
        "pickup_success": float(picked) if ran else nan,
        "stress_max": stress_gravity.stress_max[i] if picked else nan,
        "deformation_max": deformation[i] if picked else nan,
        "strain_energy": stress_gravity.strain_energy[i] if picked else nan,
        "linear_instability": lin[i] if picked else nan,
        "angular_instability": ang[i] if picked else nan,
        "deformation_controllability": controllability[i] if picked else nan,
        **{f: (features.loc[i, f] if ran else nan) for f in schema.FEATURE_COLUMNS},
        "target_force": target_force, "mass": mass, "pickup_slip": 1e-4 * rng.random() if picked else nan,
        "squeeze_time": 0.3 + 0.2 * rng.random(), "sim_time": 8.0, "wall_time": 20.0 * (1 + rng.random()),
        "solver_warnings": 0,
      }
      rows.append(row)

    with h5py.File(path / ARRAYS_DIR / array_file_name(config.object_name, young), "w") as h5:
      h5["grasp_id"] = np.arange(num)
      h5["pickup_success"] = success & (status != schema.GraspStatus.NO_CONTACT.value)
      h5["pre_contact_se"] = stress_pre.strain_energy
      h5["se_at_force"] = stress_force.strain_energy
      h5["se_under_gravity"] = stress_gravity.strain_energy
      h5["gripper_distance_at_force"] = features["gripper_sep"].to_numpy()
      h5["gripper_force_at_force"] = np.full(num, target_force)
      h5["pre_contact_stresses"] = stress_pre.von_mises.astype(np.float32)
      h5["stresses_at_force"] = stress_force.von_mises.astype(np.float32)
      h5["stresses_under_gravity"] = stress_gravity.von_mises.astype(np.float32)
      h5["pre_contact_positions"] = pre.astype(np.float32)
      h5["positions_at_force"] = at_force.astype(np.float32)
      h5["positions_under_gravity"] = under_gravity.astype(np.float32)
      h5["pure_distances"] = np.repeat(features["pure_dist"].to_numpy()[:, None], 2, axis=1)
      h5["perp_distances"] = np.repeat(features["perp_dist"].to_numpy()[:, None], 2, axis=1)
      h5["edge_distances"] = np.repeat(features["edge_dist"].to_numpy()[:, None], 2, axis=1)
      h5["num_gripper_contacts"] = np.repeat(features["num_contacts"].to_numpy()[:, None], 2, axis=1)
      h5["gripper_positions_under_gravity"] = np.repeat(0.5 * features["gripper_sep"].to_numpy()[:, None], 2, axis=1)
      h5["directions"] = np.repeat(directions[None], num, axis=0)
      h5["lin_acc_fail_accs"] = lin_dir
      h5["ang_acc_fail_accs"] = ang_dir
      h5["timed_out"] = np.zeros((num, num_dir), dtype=bool)
      if reorientation is not None:
        h5["reorientation_meshes"] = reorientation
        h5["reorientation_stresses"] = np.repeat(
          np.repeat(stress_gravity.von_mises[:, None, None].astype(np.float32), num_dir, axis=1), 4, axis=2
        )

  table = pd.DataFrame(rows, columns=list(schema.TABLE_COLUMNS))
  table.to_parquet(path / TABLE_FILE, index=False)
  run = {
    "synthetic": True,
    "object": config.object_name,
    "moduli": list(config.moduli),
    "num_grasps": config.num_grasps,
    "seed": config.seed,
    "material_model": config.material_model.value,
    "note": "written by mjdefgrasp.analysis.synthetic: a test fixture, not simulation results",
  }
  (path / RUN_FILE).write_text(json.dumps(run, indent=2))
  return path


def determined_table(num: int, *, feature: str, metric: str = "stress_max", seed: int = 0, moduli: Sequence[float] = (2e5,)) -> pd.DataFrame:
  """A results table where `metric` is a monotone function of `feature` alone; other metrics are noise."""
  rng = np.random.default_rng(seed)
  features = synthetic_features(num, rng)
  table = pd.DataFrame({c: np.full(num, np.nan) for c in schema.TABLE_COLUMNS})
  table["object"] = "synthetic"
  table["status"] = schema.GraspStatus.OK.value
  table["young"] = rng.choice(np.asarray(moduli, dtype=float), num)
  table["grasp_id"] = np.arange(num)
  for f in schema.FEATURE_COLUMNS:
    table[f] = features[f]
  for m in schema.METRIC_COLUMNS:
    table[m] = rng.random(num)
  value = features[feature].to_numpy()
  table[metric] = np.exp((value - value.mean()) / value.std())
  return table
