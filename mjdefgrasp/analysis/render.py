"""Offscreen renders of the object and hand: von Mises stress as a colour map on the flex.

The flex carries a material whose texture is a 1-D colour map (a W × 2 image); each flex vertex's
texture coordinate is its normalised value (node stress = mean von Mises of the incident
elements), rewritten in ``model.flex_texcoord`` before each frame. OpenGL interpolates the
coordinate across a triangle and then looks the colour up, so colours between nodes stay on the
colour map. Node positions are shown by setting the flex vertex bodies' slide joints.

GL backend: ``MUJOCO_GL`` when set (osmesa, egl or glfw); otherwise egl where an NVIDIA device
node exists, else osmesa. The context is created here directly rather than through
``mujoco.Renderer``, whose backend is fixed when mujoco is first imported (often before this
module, by the rest of the package).
"""

from __future__ import annotations

import os
import pathlib


def _default_backend() -> str:
  return "egl" if any(pathlib.Path("/dev").glob("nvidia[0-9]*")) else "osmesa"


# Before mujoco's first import, so that mujoco.Renderer elsewhere agrees with us.
os.environ.setdefault("MUJOCO_GL", _default_backend())

import dataclasses  # noqa: E402
import enum  # noqa: E402
import importlib  # noqa: E402

import matplotlib  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from mjdefgrasp.hand.attach import attach_hand  # noqa: E402
from mjdefgrasp.material import ElasticModel, Material  # noqa: E402
from mjdefgrasp.mesh.source import ObjectGeometry  # noqa: E402
from mjdefgrasp.scene.build import FLEX_NAME, build_scene  # noqa: E402
from mjdefgrasp.scene.load import load_spec  # noqa: E402
from mjdefgrasp.tetra.tetmesh import TetMesh  # noqa: E402

_TEXTURE_NAME = "mjdefgrasp_colormap"
_MATERIAL_NAME = "mjdefgrasp_colormap"
_HAND_GEOM_GROUP = 2  # the hand's visual geoms (models/franka_hand/hand.xml)
_FINGER_JOINTS = ("left_finger_joint", "right_finger_joint")
_HAND_FREE_JOINT = "hand_free"
_PLATFORM_JOINT = "platform_z"
# Hand pose used when a frame shows the object alone: far above the scene, out of view [m].
_PARKED_HAND_POSE = np.array([0.0, 0.0, 5.0, 1.0, 0.0, 0.0, 0.0])
_OPEN_FINGER_Q = 0.04  # [m]


class RenderUnavailable(RuntimeError):
  """No OpenGL backend could be started (message says which one and why)."""


def backend() -> str:
  return os.environ.get("MUJOCO_GL", "").strip().lower() or _default_backend()


def _gl_context(width: int, height: int):
  name = backend()
  module = {"osmesa": "mujoco.osmesa", "egl": "mujoco.egl", "glfw": "mujoco.glfw"}.get(name)
  if module is None:
    raise RenderUnavailable(f"MUJOCO_GL={name!r} is not an offscreen backend this renderer supports (osmesa, egl, glfw)")
  try:
    context = importlib.import_module(module).GLContext(width, height)
    context.make_current()
  except Exception as exc:  # backend libraries raise ImportError, OSError, GLError or RuntimeError
    raise RenderUnavailable(f"cannot start the {name} OpenGL backend: {type(exc).__name__}: {exc}") from exc
  return context


class ColorField(enum.Enum):
  """What the flex colour shows."""

  STRESS = "stress"  # von Mises stress [Pa], nodal average
  DEFORMATION = "deformation"  # displacement norm after removing rigid motion [m]


@dataclasses.dataclass(frozen=True, kw_only=True)
class RenderConfig:
  """Attributes:
    width, height: image size [px].
    colormap: matplotlib colour-map name (low → high).
    texture_width: colour-map texture resolution [texels].
    emission: material emission [-]: keeps colours readable on faces turned from the lights.
    azimuth, elevation: free camera angles [deg].
    distance_factor: camera distance / object extent [-].
    shadows: cast shadows (slow in software rendering).
    arrow_width: direction arrow shaft radius [m].
    arrow_length: direction arrow length at full scale [m].
  """

  width: int = 480
  height: int = 360
  colormap: str = "turbo"
  texture_width: int = 256
  emission: float = 0.35
  azimuth: float = 135.0
  elevation: float = -12.0
  distance_factor: float = 3.2
  shadows: bool = False
  arrow_width: float = 0.002
  arrow_length: float = 0.04


def node_values_from_elements(tet: TetMesh, element_values: np.ndarray) -> np.ndarray:
  """Mean of each node's incident element values, shape (..., n); isolated nodes get 0."""
  element_values = np.asarray(element_values, dtype=float)
  n = tet.num_nodes
  tets = np.asarray(tet.tets)
  counts = np.bincount(tets.ravel(), minlength=n).astype(float)
  flat = element_values.reshape(-1, tets.shape[0])
  out = np.zeros((flat.shape[0], n))
  for k in range(4):
    for row in range(flat.shape[0]):
      out[row] += np.bincount(tets[:, k], weights=flat[row], minlength=n)
  out /= np.maximum(counts, 1.0)
  return out.reshape(*element_values.shape[:-1], n)


def colormap_table(name: str, size: int) -> np.ndarray:
  """RGB in [0, 1] of the colour map at `size` evenly spaced values, shape (size, 3)."""
  return np.asarray(matplotlib.colormaps[name](np.linspace(0.0, 1.0, size)))[:, :3]


def decode_colormap(pixels: np.ndarray, name: str = "turbo", size: int = 256) -> np.ndarray:
  """Colour-map value in [0, 1] of each RGB pixel (..., 3), by nearest chromaticity.

  Lighting scales a pixel's RGB by a common factor (white lights, no specular), which the
  chromaticity r / (r + g + b) removes; used by tests to read values back from an image.
  """
  table = colormap_table(name, size)
  table_chroma = table / table.sum(axis=1, keepdims=True)
  pix = np.asarray(pixels, dtype=float).reshape(-1, 3)
  chroma = pix / np.maximum(pix.sum(axis=1, keepdims=True), 1e-9)
  nearest = np.argmin(((chroma[:, None, :] - table_chroma[None]) ** 2).sum(axis=2), axis=1)
  return (nearest / (size - 1)).reshape(np.shape(pixels)[:-1])


@dataclasses.dataclass(frozen=True, kw_only=True)
class Arrow:
  """start, end: world points [m], shape (3,); rgba: colour, shape (4,)."""

  start: np.ndarray
  end: np.ndarray
  rgba: tuple[float, float, float, float] = (0.1, 0.1, 0.1, 1.0)


class SceneRenderer:
  """Renders one object (any material: the render scene uses StVK, which needs no plugin) with the hand.

  Use as a context manager, or call close(); the GL context is released there.
  """

  def __init__(self, obj: ObjectGeometry, *, young: float = 2e5, config: RenderConfig = RenderConfig()):
    self.object = obj
    self.config = config
    scene = build_scene(obj, Material(model=ElasticModel.STVK, young=young))
    self.offset = np.asarray(scene.offset, dtype=float)
    spec = load_spec(scene)
    self._add_colormap(spec)
    attach_hand(spec, pose_world=_PARKED_HAND_POSE, prefix="hand_")
    self.model = spec.compile()
    self.data = mujoco.MjData(self.model)
    m = self.model
    m.vis.global_.offwidth = max(int(m.vis.global_.offwidth), config.width)
    m.vis.global_.offheight = max(int(m.vis.global_.offheight), config.height)
    flex = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_FLEX, FLEX_NAME)
    self._vert_adr = int(m.flex_vertadr[flex])
    self._vert_num = int(m.flex_vertnum[flex])
    if self._vert_num != obj.tet.num_nodes:
      raise ValueError(f"flex has {self._vert_num} vertices, the tetrahedral mesh {obj.tet.num_nodes} nodes")
    self._texcoord_adr = int(m.flex_texcoordadr[flex])
    self._init_vertex_joints()
    self._hand_qpos = int(m.jnt_qposadr[self._joint("hand_" + _HAND_FREE_JOINT)])
    self._finger_qpos = np.array([m.jnt_qposadr[self._joint("hand_" + j)] for j in _FINGER_JOINTS])
    platform = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, _PLATFORM_JOINT)
    self._platform_qpos = int(m.jnt_qposadr[platform]) if platform >= 0 else None
    self._context = _gl_context(config.width, config.height)
    try:
      self._mjr = mujoco.MjrContext(m, mujoco.mjtFontScale.mjFONTSCALE_150)
      mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._mjr)
    except Exception as exc:  # MjrContext raises a plain Exception when GL is unusable
      self._context.free()
      raise RenderUnavailable(f"{backend()} context started but MuJoCo cannot render with it: {exc}") from exc
    self._scene = mujoco.MjvScene(m, maxgeom=4000)
    self._option = mujoco.MjvOption()
    self._camera = mujoco.MjvCamera()
    self._camera.type = mujoco.mjtCamera.mjCAMERA_FREE
    self._scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = int(config.shadows)
    self._viewport = mujoco.MjrRect(0, 0, config.width, config.height)

  # --- set-up -------------------------------------------------------------------------------
  def _joint(self, name: str) -> int:
    i = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_JOINT, name)
    if i < 0:
      raise ValueError(f"render model has no joint {name!r}")
    return i

  def _add_colormap(self, spec: mujoco.MjSpec) -> None:
    size = self.config.texture_width
    rgb = np.round(255 * colormap_table(self.config.colormap, size)).astype(np.uint8)
    texture = spec.add_texture(name=_TEXTURE_NAME, type=mujoco.mjtTexture.mjTEXTURE_2D, width=size, height=2, nchannel=3)
    texture.data = np.repeat(rgb[None], 2, axis=0).tobytes()
    material = spec.add_material(name=_MATERIAL_NAME, emission=self.config.emission, specular=0.0, shininess=0.0)
    material.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = _TEXTURE_NAME
    flex = spec.flex(FLEX_NAME)
    flex.material = _MATERIAL_NAME
    flex.rgba = [1.0, 1.0, 1.0, 1.0]  # rgba multiplies the texture colour
    flex.texcoord = np.full(2 * self.object.tet.num_nodes, 0.5)

  def _init_vertex_joints(self) -> None:
    m, d = self.model, self.data
    mujoco.mj_kinematics(m, d)
    bodies = m.flex_vertbodyid[self._vert_adr:self._vert_adr + self._vert_num]
    self._rest = d.xpos[bodies].copy()
    self._vertex_qpos = np.empty((self._vert_num, 3), dtype=np.int64)
    self._vertex_axes_inv = np.empty((self._vert_num, 3, 3))
    for v, body in enumerate(bodies):
      start, count = int(m.body_jntadr[body]), int(m.body_jntnum[body])
      if count != 3 or not np.all(m.jnt_type[start:start + 3] == mujoco.mjtJoint.mjJNT_SLIDE):
        raise ValueError(f"flex vertex {v} is not a body with three slide joints; cannot show node positions")
      self._vertex_qpos[v] = m.jnt_qposadr[start:start + 3]
      self._vertex_axes_inv[v] = np.linalg.inv(d.xaxis[start:start + 3].T)

  # --- state ---------------------------------------------------------------------------------
  def set_state(
    self,
    *,
    positions: np.ndarray | None = None,
    hand_pose: np.ndarray | None = None,
    finger_q: np.ndarray | float = _OPEN_FINGER_Q,
    platform_z: float = 0.0,
  ) -> None:
    """Node positions (world, (n, 3) [m]; None: rest), hand pose (world [p, q]; None: out of view),
    finger joint q per finger [m] and the platform's slide (≤ 0 [m])."""
    m, d = self.model, self.data
    d.qpos[:] = m.qpos0
    if positions is not None:
      positions = np.asarray(positions, dtype=float)
      if positions.shape != self._rest.shape:
        raise ValueError(f"positions must have shape {self._rest.shape}, got {positions.shape}")
      q = np.einsum("vij,vj->vi", self._vertex_axes_inv, positions - self._rest)
      d.qpos[self._vertex_qpos.ravel()] = q.ravel()
    pose = _PARKED_HAND_POSE if hand_pose is None else np.asarray(hand_pose, dtype=float)
    d.qpos[self._hand_qpos:self._hand_qpos + 7] = pose
    d.qpos[self._hand_qpos + 3:self._hand_qpos + 7] /= np.linalg.norm(pose[3:])
    d.qpos[self._finger_qpos] = np.broadcast_to(np.asarray(finger_q, dtype=float), (2,))
    if self._platform_qpos is not None:
      d.qpos[self._platform_qpos] = platform_z
    mujoco.mj_kinematics(m, d)
    mujoco.mj_flex(m, d)

  def set_colors(self, node_values: np.ndarray | None, scale: float | None = None) -> float:
    """Colours the flex by node values (n,) over [0, scale] (scale None: their maximum); returns the scale."""
    tc = self.model.flex_texcoord[self._texcoord_adr:self._texcoord_adr + self._vert_num]
    if node_values is None:
      tc[:] = 0.0
      return 0.0
    values = np.asarray(node_values, dtype=float)
    if scale is None:
      scale = float(np.max(values)) if values.size else 0.0
    unit = np.clip(values / scale, 0.0, 1.0) if scale > 0 else np.zeros_like(values)
    half_texel = 0.5 / self.config.texture_width
    tc[:, 0] = half_texel + unit * (1.0 - 2.0 * half_texel)
    tc[:, 1] = 0.5
    return float(scale)

  def look_at(self, target: np.ndarray, *, extent: float | None = None, azimuth: float | None = None, elevation: float | None = None) -> None:
    """Points the free camera at `target` [m] from distance_factor × extent."""
    if extent is None:
      extent = float(np.ptp(self.object.tet.nodes, axis=0).max())
    self._camera.lookat[:] = target
    self._camera.distance = self.config.distance_factor * extent
    self._camera.azimuth = self.config.azimuth if azimuth is None else azimuth
    self._camera.elevation = self.config.elevation if elevation is None else elevation

  def object_centre(self) -> np.ndarray:
    return self.data.flexvert_xpos[self._vert_adr:self._vert_adr + self._vert_num].mean(axis=0)

  # --- drawing -------------------------------------------------------------------------------
  def render(self, *, arrows: tuple[Arrow, ...] = (), show_hand: bool = True) -> np.ndarray:
    """The current state as an RGB image, shape (height, width, 3), uint8."""
    self._option.geomgroup[_HAND_GEOM_GROUP] = int(show_hand)
    self._option.sitegroup[:] = 0  # the hand's pad and grasp sites are markers, not geometry
    mujoco.mjv_updateScene(self.model, self.data, self._option, None, self._camera, mujoco.mjtCatBit.mjCAT_ALL, self._scene)
    for arrow in arrows:
      if self._scene.ngeom >= self._scene.maxgeom:
        break
      geom = self._scene.geoms[self._scene.ngeom]
      mujoco.mjv_initGeom(geom, mujoco.mjtGeom.mjGEOM_ARROW, np.zeros(3), np.zeros(3), np.zeros(9), np.asarray(arrow.rgba, dtype=np.float32))
      mujoco.mjv_connector(geom, mujoco.mjtGeom.mjGEOM_ARROW, self.config.arrow_width, np.asarray(arrow.start, float), np.asarray(arrow.end, float))
      # mjv_initGeom leaves these unset; an arbitrary category makes mjr_render skip the geom.
      geom.category = mujoco.mjtCatBit.mjCAT_DECOR
      geom.objtype = mujoco.mjtObj.mjOBJ_UNKNOWN
      geom.objid = -1
      geom.segid = -1
      self._scene.ngeom += 1
    mujoco.mjr_render(self._viewport, self._scene, self._mjr)
    image = np.empty((self.config.height, self.config.width, 3), dtype=np.uint8)
    mujoco.mjr_readPixels(image, None, self._viewport, self._mjr)
    return image[::-1].copy()

  def project(self, points: np.ndarray) -> np.ndarray:
    """Pixel (column, row) of world points [m] (..., 3) in the last rendered frame."""
    cam = self._scene.camera[0]
    pos = 0.5 * (np.asarray(self._scene.camera[0].pos) + np.asarray(self._scene.camera[1].pos))
    forward = np.asarray(cam.forward, dtype=float)
    up = np.asarray(cam.up, dtype=float)
    right = np.cross(forward, up)
    rel = np.asarray(points, dtype=float) - pos
    depth = rel @ forward
    x = (rel @ right) / depth * cam.frustum_near
    y = (rel @ up) / depth * cam.frustum_near
    # mjr_render fills a zero frustum_width from the viewport's aspect ratio.
    half_width = cam.frustum_width or 0.5 * (cam.frustum_top - cam.frustum_bottom) * self.config.width / self.config.height
    left, right_edge = cam.frustum_center - half_width, cam.frustum_center + half_width
    column = (x - left) / (right_edge - left) * self.config.width
    row = (cam.frustum_top - y) / (cam.frustum_top - cam.frustum_bottom) * self.config.height
    return np.stack([column, row], axis=-1)

  def close(self) -> None:
    if self._context is not None:
      self._mjr.free()
      self._context.free()
      self._context = None

  def __enter__(self) -> SceneRenderer:
    return self

  def __exit__(self, *exc) -> None:
    self.close()
