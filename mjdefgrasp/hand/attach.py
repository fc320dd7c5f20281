"""Attach the parallel-jaw hand into a scene's MjSpec; names and ids of its parts."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import mujoco
import numpy as np

from mjdefgrasp import _paths
from mjdefgrasp.errors import InputError
from mjdefgrasp.hand import mjcf
from mjdefgrasp.hand.geometry import FRANKA, HandGeometry

FINGERS = ("left_finger", "right_finger")
"""Finger order of every per-finger array: left (+x side of the hand) first."""

HAND_DRIVE_ACTUATORS = tuple(f"hand_{k}_{a}" for k in ("force", "torque") for a in "xyz")

# A platform geom on the world body cannot be excluded body-wise without also excluding every
# other world geom, so collision bits separate it instead (see _separate_from_world_platform).
_PLATFORM_CONTYPE = 2
_HAND_CONTYPE = 4


def hand_xml_path() -> Path:
  return _paths.models_dir() / "franka_hand" / "hand.xml"


def load_hand_spec(geometry: HandGeometry = FRANKA) -> mujoco.MjSpec:
  """The hand as a standalone MjSpec: hand.xml for FRANKA, generated text otherwise."""
  if geometry == FRANKA:
    path = hand_xml_path()
    spec = mujoco.MjSpec.from_file(str(path))
    # Absolute mesh paths: after attach the parent's model directory would be used to resolve them.
    for mesh in spec.meshes:
      mesh.file = str((path.parent / spec.meshdir / mesh.file).resolve())
    spec.meshdir = ""
    return spec
  return mujoco.MjSpec.from_string(mjcf.hand_xml(geometry, pad_mesh_file=None))


@dataclasses.dataclass(frozen=True, kw_only=True)
class HandIds:
  """Integer ids and addresses of the hand in one compiled model; per-finger arrays are (left, right).

  hand_body: id of the hand (palm) body.
  free_qpos: qpos address of the hand's free joint (7 entries: position [m], quaternion w x y z).
  free_dof: dof address of the free joint (6: linear velocity world [m/s], angular velocity local).
  finger_bodies, finger_joints, finger_qpos, finger_dofs: shape (2,).
  finger_actuators: shape (2,); ctrl = closing force [N].
  hand_actuators: shape (6,); ctrl = world force [N] at the hand origin, then world torque [N·m].
  pad_geoms: the pads' collision geoms, shape (2,).
  finger_geoms: every collision geom of each finger (pad and finger body), shape (2, k).
  finger_locks: ids of the finger-freezing joint equalities, shape (2,).
  pad_sites: sites at the centre of each pad's contact face, shape (2,).
  grasp_site: site midway between the pad centres; distal_site: midway between the distal edges.
  """

  hand_body: int
  free_qpos: int
  free_dof: int
  finger_bodies: np.ndarray
  finger_joints: np.ndarray
  finger_qpos: np.ndarray
  finger_dofs: np.ndarray
  finger_actuators: np.ndarray
  hand_actuators: np.ndarray
  pad_geoms: np.ndarray
  finger_geoms: np.ndarray
  finger_locks: np.ndarray
  pad_sites: np.ndarray
  grasp_site: int
  distal_site: int


@dataclasses.dataclass(frozen=True, kw_only=True)
class HandHandles:
  """Names of the attached hand's parts (prefix included); `ids(model)` resolves them."""

  prefix: str
  geometry: HandGeometry

  def name(self, local: str) -> str:
    return self.prefix + local

  def ids(self, model: mujoco.MjModel) -> HandIds:
    def get(kind: mujoco.mjtObj, local: str) -> int:
      i = mujoco.mj_name2id(model, kind, self.name(local))
      if i < 0:
        raise InputError(f"model has no {kind.name[6:].lower()} named {self.name(local)!r}")
      return i

    obj = mujoco.mjtObj
    fingers = np.array([get(obj.mjOBJ_BODY, f) for f in FINGERS])
    joints = np.array([get(obj.mjOBJ_JOINT, f"{f}_joint") for f in FINGERS])
    free = get(obj.mjOBJ_JOINT, "hand_free")
    finger_geoms = np.array([
      [get(obj.mjOBJ_GEOM, f"{f}_pad"), get(obj.mjOBJ_GEOM, f"{f}_collision")] for f in FINGERS
    ])
    return HandIds(
      hand_body=get(obj.mjOBJ_BODY, "hand"),
      free_qpos=int(model.jnt_qposadr[free]),
      free_dof=int(model.jnt_dofadr[free]),
      finger_bodies=fingers,
      finger_joints=joints,
      finger_qpos=model.jnt_qposadr[joints].copy(),
      finger_dofs=model.jnt_dofadr[joints].copy(),
      finger_actuators=np.array([get(obj.mjOBJ_ACTUATOR, f"{f}_motor") for f in FINGERS]),
      hand_actuators=np.array([get(obj.mjOBJ_ACTUATOR, a) for a in HAND_DRIVE_ACTUATORS]),
      pad_geoms=finger_geoms[:, 0].copy(),
      finger_geoms=finger_geoms,
      finger_locks=np.array([get(obj.mjOBJ_EQUALITY, f"{f}_lock") for f in FINGERS]),
      pad_sites=np.array([get(obj.mjOBJ_SITE, f"{f}_pad_centre") for f in FINGERS]),
      grasp_site=get(obj.mjOBJ_SITE, "grasp_centre"),
      distal_site=get(obj.mjOBJ_SITE, "distal_midpoint"),
    )


def _check_pose(pose_world: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
  pose = np.asarray(pose_world, dtype=float)
  if pose.shape != (7,) or not np.all(np.isfinite(pose)):
    raise InputError(f"hand pose must be 7 finite numbers [px py pz qw qx qy qz], got {pose.tolist()}")
  norm = np.linalg.norm(pose[3:])
  if norm < 1e-9:
    raise InputError("hand pose quaternion has zero norm")
  return pose[:3], pose[3:] / norm


def _separate_from_world_platform(spec: mujoco.MjSpec, platform: mujoco.MjsGeom, hand_bodies) -> None:
  # Contact iff (contype1 & conaffinity2) or (contype2 & conaffinity1). With every other geom and
  # flex at the default contype = conaffinity = 1, the platform (2, 1) and hand (4, 1) still touch
  # everything else but not each other.
  platform.contype = _PLATFORM_CONTYPE
  platform.conaffinity = 1
  for body in hand_bodies:
    for geom in body.geoms:
      if geom.contype or geom.conaffinity:
        geom.contype = _HAND_CONTYPE
        geom.conaffinity = 1


def attach_hand(
  spec: mujoco.MjSpec,
  *,
  pose_world: np.ndarray,
  geometry: HandGeometry = FRANKA,
  prefix: str = "",
  platform: str | None = "platform",
) -> HandHandles:
  """Attaches the hand to `spec`'s world body at `pose_world`, fingers fully open.

  Args:
    spec: scene to edit in place; it keeps its own <option>, the hand brings none.
    pose_world: hand pose [px py pz qw qx qy qz] in the world frame (the free joint's qpos0).
    geometry: dimensions and masses.
    prefix: prepended to every name of the hand (to attach several hands).
    platform: name of the body, or of a geom, that the hand must never collide with; it must
      already be in `spec`. None: no platform.
  """
  position, quat = _check_pose(pose_world)
  child = load_hand_spec(geometry)
  hand = child.body("hand")
  hand.pos = position
  hand.quat = quat
  spec.worldbody.add_frame().attach_body(hand, prefix, "")
  handles = HandHandles(prefix=prefix, geometry=geometry)
  hand_bodies = [spec.body(handles.name(n)) for n in ("hand", *FINGERS)]
  if platform is not None:
    platform_body = spec.body(platform)
    if platform_body is None:
      geom = spec.geom(platform)
      if geom is None:
        raise InputError(f"scene has no body or geom named {platform!r} to keep the hand off")
      platform_body = geom.parent
      if platform_body.name == "world":
        _separate_from_world_platform(spec, geom, hand_bodies)
        return handles
    for body in hand_bodies:
      spec.add_exclude(bodyname1=body.name, bodyname2=platform_body.name)
  return handles
