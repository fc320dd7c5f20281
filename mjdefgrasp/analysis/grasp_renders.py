"""Renders of recorded grasps: lowest- and highest-valued grasp per metric, and one grasp's tests as a GIF."""

from __future__ import annotations

import dataclasses
import pathlib

import numpy as np
import pandas as pd

from mjdefgrasp.analysis import render
from mjdefgrasp.analysis.directions import protocol_directions
from mjdefgrasp.analysis.results import CONTINUOUS_METRICS, Results, ResultsDir
from mjdefgrasp.dataset import schema
from mjdefgrasp.errors import InputError
from mjdefgrasp.mesh.source import ObjectGeometry, load_object
from mjdefgrasp.metrics.deformation import best_rigid_transform, deformation_field
from mjdefgrasp.protocol.config import PickupConfig

_DEFORMATION_METRICS = ("deformation_max", "deformation_controllability")
_ACCELERATION_ARRAYS = {"linear_instability": "lin_acc_fail_accs", "angular_instability": "ang_acc_fail_accs"}
_STATE_ARRAYS = (
  "pre_contact_positions", "positions_at_force", "positions_under_gravity",
  "pre_contact_stresses", "stresses_at_force", "stresses_under_gravity",
  "gripper_positions_under_gravity", "directions", "lin_acc_fail_accs", "ang_acc_fail_accs",
)
_MAX_FINGER_Q = 0.04  # [m], the hand's finger travel


@dataclasses.dataclass(frozen=True, kw_only=True)
class GraspRenderConfig:
  """Attributes:
    render: image settings.
    platform_drop: how far the platform is drawn lowered once the object is picked up [m]; None:
      as far as the run lowered it (its protocol's pickup.platform_drop in run.json).
    min_arrow_fraction: shortest direction arrow as a fraction of arrow_length [-].
    animation_frame_ms: GIF frame duration [ms].
    animation_directions: reorientation directions shown in the animation.
    closing_frames, pickup_frames: interpolated frames of those phases.
  """

  render: render.RenderConfig = render.RenderConfig()
  platform_drop: float | None = None
  min_arrow_fraction: float = 0.15
  animation_frame_ms: int = 450
  animation_directions: int = 2
  closing_frames: int = 3
  pickup_frames: int = 2


@dataclasses.dataclass(frozen=True, kw_only=True)
class RenderedImage:
  """path: PNG or GIF; caption: one line for the report."""

  path: pathlib.Path
  caption: str


def _object_source(results_dir: ResultsDir, object_name: str) -> str:
  """Where to load an object from: a source recorded in run.json, else its name (a primitive)."""
  run = results_dir.run
  objects = run.get("objects")
  if isinstance(objects, dict) and isinstance(objects.get(object_name), dict):
    return str(objects[object_name].get("source", object_name))
  if isinstance(objects, list):
    for entry in objects:
      if isinstance(entry, dict) and entry.get("name") == object_name and "source" in entry:
        return str(entry["source"])
  if isinstance(run.get("source"), str) and run.get("object") == object_name:
    return run["source"]
  return object_name


def _platform_drop(results_dir: ResultsDir, config: GraspRenderConfig) -> float:
  """[m] config's, else the run's protocol's, else the protocol default's."""
  if config.platform_drop is not None:
    return float(config.platform_drop)
  drop = results_dir.run
  for key in ("config", "protocol", "pickup", "platform_drop"):
    drop = drop.get(key) if isinstance(drop, dict) else None
  return float(drop) if isinstance(drop, (int, float)) and not isinstance(drop, bool) else PickupConfig().platform_drop


def _to_world(positions: np.ndarray, obj: ObjectGeometry, offset: np.ndarray) -> np.ndarray:
  """Arrays may hold mesh-frame or world positions: decide on the first state's distance to each."""
  first = positions.reshape(-1, *positions.shape[-2:])[0]
  world_error = np.abs(first - (obj.tet.nodes + offset)).mean()
  mesh_error = np.abs(first - obj.tet.nodes).mean()
  return positions + offset if mesh_error < world_error else positions


def _pose_world(row: pd.Series, offset: np.ndarray) -> np.ndarray:
  pose = row[list(schema.POSE_COLUMNS)].to_numpy(dtype=float)
  pose[:3] += offset
  return pose


def _finger_q(row: pd.Series, arrays: dict, index: int) -> np.ndarray:
  recorded = arrays.get("gripper_positions_under_gravity")
  if recorded is not None:
    q = np.asarray(recorded[index], dtype=float)
    if np.all(np.isfinite(q)) and np.all((q >= 0) & (q <= _MAX_FINGER_Q)):
      return q
  sep = float(row.get("gripper_sep", np.nan))
  if np.isfinite(sep):
    return np.full(2, np.clip(0.5 * sep, 0.0, _MAX_FINGER_Q))
  return np.full(2, _MAX_FINGER_Q)


def _arrows(positions: np.ndarray, directions: np.ndarray, values: np.ndarray, cap: float, config: GraspRenderConfig):
  """Arrows radiating from the object's bounding sphere (from the centre they would hide inside it)."""
  from matplotlib import colormaps

  centre = positions.mean(axis=0)
  radius = float(np.linalg.norm(positions - centre, axis=1).max())

  cmap = colormaps["viridis"]
  arrows = []
  for direction, value in zip(directions, values):
    fraction = np.clip(value / cap, 0.0, 1.0) if np.isfinite(value) and cap > 0 else 0.0
    length = config.render.arrow_length * max(config.min_arrow_fraction, fraction)
    start = centre + radius * direction
    arrows.append(render.Arrow(start=start, end=start + length * direction, rgba=tuple(cmap(fraction))))
  return tuple(arrows)


class _ObjectView:
  """Arrays and the renderer of one object of one results set."""

  def __init__(self, results: Results, object_name: str, config: GraspRenderConfig):
    rows = results.table[results.table["object"] == object_name]
    first_dir = results.dir_of(rows.index[0])
    self.object = load_object(_object_source(first_dir, object_name))
    self.results = results
    self.config = config
    self.renderer = render.SceneRenderer(self.object, config=config.render)
    self.offset = self.renderer.offset

  def arrays(self, label) -> dict[str, np.ndarray]:
    table = self.results.table
    d = self.results.dir_of(label)
    row = table.loc[label]
    arrays = d.read_arrays(row["object"], float(row["young"]), _STATE_ARRAYS, [int(row["grasp_id"])])
    out = {k: v[0] for k, v in arrays.items()}
    for key in ("pre_contact_positions", "positions_at_force", "positions_under_gravity"):
      if key in out:
        if out[key].shape != self.object.tet.nodes.shape:
          raise InputError(f"{d.path}: {key} has {out[key].shape[0]} nodes, the object mesh {self.object.tet.num_nodes}")
        out[key] = _to_world(np.asarray(out[key], dtype=float), self.object, self.offset)
    return out

  def close(self) -> None:
    self.renderer.close()


def _field(field: render.ColorField, obj: ObjectGeometry, state: dict, stresses_key: str, positions_key: str) -> np.ndarray | None:
  if field is render.ColorField.STRESS:
    if stresses_key not in state:
      return None
    return render.node_values_from_elements(obj.tet, state[stresses_key])
  if "pre_contact_positions" not in state or positions_key not in state:
    return None
  return np.linalg.norm(deformation_field(state["pre_contact_positions"], state[positions_key]), axis=-1)


def render_extremes(results: Results, out_dir: pathlib.Path, config: GraspRenderConfig = GraspRenderConfig()) -> tuple[list[RenderedImage], list[str]]:
  """Per object and continuous metric, a panel of the lowest- and highest-valued grasp under gravity.

  Returns the images and one-line notices for what could not be rendered.
  """
  import matplotlib.pyplot as plt
  from matplotlib import cm, colors

  images, notices = [], []
  out_dir.mkdir(parents=True, exist_ok=True)
  for object_name, group in results.table.groupby("object", sort=True):
    try:
      view = _ObjectView(results, object_name, config)
    except InputError as exc:
      notices.append(f"{object_name}: no renders ({exc})")
      continue
    try:
      for metric in CONTINUOUS_METRICS:
        valid = group[np.isfinite(group[metric].to_numpy(dtype=float))]
        if valid.empty:
          notices.append(f"{object_name}: no grasp has a value of {metric}; not rendered")
          continue
        labels = (valid[metric].idxmin(), valid[metric].idxmax())
        field = render.ColorField.DEFORMATION if metric in _DEFORMATION_METRICS else render.ColorField.STRESS
        states, values = [], []
        try:
          recorded = [view.arrays(label) for label in labels]
        except InputError as exc:
          notices.append(f"{object_name}: {metric}: not rendered ({exc})")
          continue
        for label, state in zip(labels, recorded):
          positions_key = "positions_under_gravity" if "positions_under_gravity" in state else "positions_at_force"
          stresses_key = "stresses_under_gravity" if positions_key == "positions_under_gravity" else "stresses_at_force"
          if positions_key not in state:
            break
          states.append((label, state, positions_key))
          values.append(_field(field, view.object, state, stresses_key, positions_key))
        if len(states) != 2:
          notices.append(f"{object_name}: {metric}: node positions missing from the arrays; not rendered")
          continue
        finite = [v for v in values if v is not None]
        scale = max((float(np.max(v)) for v in finite), default=0.0)
        frames = []
        for (label, state, positions_key), value in zip(states, values):
          row = results.table.loc[label]
          positions = state[positions_key]
          view.renderer.set_state(
            positions=positions, hand_pose=_pose_world(row, view.offset), finger_q=_finger_q(row, state, 0),
            platform_z=-_platform_drop(results.dir_of(label), config) if positions_key == "positions_under_gravity" else 0.0,
          )
          view.renderer.set_colors(value, scale)
          view.renderer.look_at(positions.mean(axis=0))
          arrows = ()
          if metric in _ACCELERATION_ARRAYS and _ACCELERATION_ARRAYS[metric] in state:
            accs = state[_ACCELERATION_ARRAYS[metric]]
            dirs = state.get("directions", protocol_directions())
            arrows = _arrows(positions, dirs, accs, float(np.nanmax(group[metric])) or 1.0, config)
          frames.append((row, view.renderer.render(arrows=arrows)))
        fig, axes = plt.subplots(1, 2, figsize=(9.5, 3.9))
        for ax, (row, image), which in zip(axes, frames, ("lowest", "highest")):
          ax.imshow(image)
          ax.set_axis_off()
          ax.set_title(f"{which} {metric} = {row[metric]:.3g}\ngrasp {int(row['grasp_id'])}, E = {row['young']:g} Pa", fontsize=9)
        unit = "von Mises stress [Pa]" if field is render.ColorField.STRESS else "deformation [m]"
        mappable = cm.ScalarMappable(norm=colors.Normalize(0.0, scale), cmap=config.render.colormap)
        fig.colorbar(mappable, ax=list(axes), fraction=0.03, pad=0.02, label=unit)
        path = out_dir / f"extremes_{object_name}_{metric}.png"
        fig.savefig(path, dpi=100, bbox_inches="tight")
        plt.close(fig)
        arrows_note = "; arrows: the 16 directions, length ∝ failure acceleration" if metric in _ACCELERATION_ARRAYS else ""
        images.append(RenderedImage(path=path, caption=f"{object_name}: lowest and highest {metric} (colour: {unit}{arrows_note})"))
    finally:
      view.close()
  return images, notices


def _transform_pose(pose: np.ndarray, rotation: np.ndarray, translation: np.ndarray) -> np.ndarray:
  import mujoco

  hand = np.zeros(9)
  mujoco.mju_quat2Mat(hand, pose[3:] / np.linalg.norm(pose[3:]))
  quat = np.zeros(4)
  mujoco.mju_mat2Quat(quat, (rotation @ hand.reshape(3, 3)).ravel())
  return np.concatenate([rotation @ pose[:3] + translation, quat])


def _label(image: np.ndarray, text: str) -> np.ndarray:
  from PIL import Image, ImageDraw

  picture = Image.fromarray(image)
  draw = ImageDraw.Draw(picture)
  draw.rectangle([0, 0, picture.width, 22], fill=(0, 0, 0))
  draw.text((6, 5), text, fill=(255, 255, 255))
  return np.asarray(picture)


def animate_grasp(results: Results, label, path: pathlib.Path, config: GraspRenderConfig = GraspRenderConfig()) -> RenderedImage:
  """GIF of one grasp: squeeze, pickup, reorientation states, and the linear / angular failure accelerations."""
  from PIL import Image

  row = results.table.loc[label]
  view = _ObjectView(results, row["object"], config)
  try:
    state = view.arrays(label)
    d = results.dir_of(label)
    platform_drop = _platform_drop(d, config)
    reorientation = d.read_arrays(row["object"], float(row["young"]), ("reorientation_meshes", "reorientation_stresses"), [int(row["grasp_id"])])
    tet = view.object.tet
    r = view.renderer
    pose = _pose_world(row, view.offset)
    pre = state["pre_contact_positions"]
    force = state.get("positions_at_force", pre)
    gravity = state.get("positions_under_gravity", force)
    s_pre = render.node_values_from_elements(tet, state["pre_contact_stresses"]) if "pre_contact_stresses" in state else np.zeros(len(pre))
    s_force = render.node_values_from_elements(tet, state["stresses_at_force"]) if "stresses_at_force" in state else s_pre
    s_gravity = render.node_values_from_elements(tet, state["stresses_under_gravity"]) if "stresses_under_gravity" in state else s_force
    q_force = _finger_q(row, {}, 0)
    q_gravity = _finger_q(row, state, 0)
    scale = float(max(s_force.max(), s_gravity.max(), 1e-12))
    frames = []
    r.look_at(pre.mean(axis=0))

    def shoot(text, positions, values, q, hand_pose=pose, platform=0.0, arrows=()):
      r.set_state(positions=positions, hand_pose=hand_pose, finger_q=q, platform_z=platform)
      r.set_colors(values, scale)
      frames.append(_label(r.render(arrows=arrows), text))

    for k in range(config.closing_frames + 1):
      t = k / config.closing_frames
      shoot(f"squeeze {t:.0%} (colour: von Mises, 0 to {scale:.3g} Pa)", (1 - t) * pre + t * force, (1 - t) * s_pre + t * s_force,
            (1 - t) * _MAX_FINGER_Q + t * q_force)
    for k in range(1, config.pickup_frames + 1):
      t = k / config.pickup_frames
      shoot("pickup test" + (" (success)" if row.get("pickup_success") == 1 else ""), (1 - t) * force + t * gravity,
            (1 - t) * s_force + t * s_gravity, (1 - t) * q_force + t * q_gravity, platform=-t * platform_drop)
    if "reorientation_meshes" in reorientation:
      meshes = _to_world(np.asarray(reorientation["reorientation_meshes"][0], dtype=float), view.object, view.offset)
      stresses = reorientation.get("reorientation_stresses")
      directions = state.get("directions", protocol_directions())
      for dnum in range(min(config.animation_directions, meshes.shape[0])):
        for k in range(meshes.shape[1]):
          rotation, translation = best_rigid_transform(gravity, meshes[dnum, k])
          values = render.node_values_from_elements(tet, stresses[0, dnum, k]) if stresses is not None else s_gravity
          axis = directions[dnum]
          shoot(f"reorientation about ({axis[0]:.2f}, {axis[1]:.2f}, {axis[2]:.2f}), {45 * (k + 1)} deg", meshes[dnum, k], values,
                q_gravity, hand_pose=_transform_pose(pose, rotation, translation), platform=-platform_drop)
    directions = state.get("directions", protocol_directions())
    for key, name, unit in (("lin_acc_fail_accs", "linear", "m/s^2"), ("ang_acc_fail_accs", "angular", "rad/s^2")):
      if key in state:
        accs = np.asarray(state[key], dtype=float)
        cap = float(np.nanmax(accs)) if np.any(np.isfinite(accs)) else 1.0
        shoot(f"{name} acceleration test: arrows = failure acc. per direction (max {cap:.3g} {unit})", gravity, s_gravity,
              q_gravity, platform=-platform_drop, arrows=_arrows(gravity, directions, accs, cap, config))
  finally:
    view.close()
  path.parent.mkdir(parents=True, exist_ok=True)
  pictures = [Image.fromarray(f) for f in frames]
  pictures[0].save(path, save_all=True, append_images=pictures[1:], duration=config.animation_frame_ms, loop=0)
  return RenderedImage(path=path, caption=f"{row['object']} grasp {int(row['grasp_id'])}, E = {row['young']:g} Pa: the four tests")


def animation_choice(table: pd.DataFrame) -> object | None:
  """The grasp to animate: the OK grasp with the highest linear failure acceleration (a grasp that held)."""
  ok = table[(table["status"] == schema.GraspStatus.OK.value) & np.isfinite(table["linear_instability"].to_numpy(dtype=float))]
  if ok.empty:
    return None
  return ok["linear_instability"].idxmax()
