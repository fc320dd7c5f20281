"""Stress renders: a prism squeezed between the pads shows hotter colours at the pads than at its free end."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from mjdefgrasp.analysis import render
from mjdefgrasp.hand.attach import attach_hand
from mjdefgrasp.hand.geometry import FRANKA
from mjdefgrasp.material import ElasticModel, Material
from mjdefgrasp.mesh.source import load_object
from mjdefgrasp.metrics.stress import stress_summary
from mjdefgrasp.scene.build import build_scene
from mjdefgrasp.scene.load import load_spec
from mjdefgrasp.tetra.tetmesh import TetMesh

YOUNG = 2e4  # [Pa]: soft, so the dents are visible
FINGER_FORCE = 3.0  # [N] per finger
RAMP_STEPS = 300
STEPS = 600  # at the scene's 1 ms step
GRASP_X = 0.03  # grasp centre along the prism's long (x) axis, mesh frame [m]; the free end is at x = -0.05
GRASP_DEPTH = 0.012  # pad centre below the prism's top face [m]
WINDOW = 4  # half size of the pixel window read at each point [px]


def _renderer(obj, **kwargs):
  try:
    return render.SceneRenderer(obj, config=render.RenderConfig(width=480, height=360, **kwargs))
  except render.RenderUnavailable as exc:
    pytest.skip(f"no OpenGL backend: {exc}")


def _squeezed_prism():
  obj = load_object("prism")
  material = Material(model=ElasticModel.STVK, young=YOUNG)
  scene = build_scene(obj, material)
  spec = load_spec(scene)
  lo, hi = obj.tet.nodes.min(axis=0), obj.tet.nodes.max(axis=0)
  # Close along the prism's narrow y axis, approach from above: hand x → world y, hand z → -z.
  rotation = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
  quat = np.zeros(4)
  mujoco.mju_mat2Quat(quat, rotation.ravel())
  centre = np.array([GRASP_X, 0.5 * (lo[1] + hi[1]), hi[2] - GRASP_DEPTH]) + scene.offset
  pose = np.concatenate([centre - FRANKA.pad_centre_z * rotation[:, 2], quat])
  hand = attach_hand(spec, pose_world=pose, prefix="h_")
  model = spec.compile()
  data = mujoco.MjData(model)
  ids = hand.ids(model)
  data.qpos[ids.finger_qpos] = 0.5 * (hi[1] - lo[1]) + 0.002
  for step in range(STEPS):
    data.ctrl[ids.finger_actuators] = FINGER_FORCE * min(1.0, step / RAMP_STEPS)
    mujoco.mj_step(model, data)
  assert np.isfinite(data.qpos).all()
  positions = data.flexvert_xpos.copy()
  stress = stress_summary(material, obj.tet, positions)
  return {
    "obj": obj, "offset": scene.offset, "positions": positions, "von_mises": stress.von_mises,
    "hand_pose": data.qpos[ids.free_qpos:ids.free_qpos + 7].copy(), "finger_q": data.qpos[ids.finger_qpos].copy(),
    "pads": data.site_xpos[ids.pad_sites].copy(), "lo": lo + scene.offset, "hi": hi + scene.offset,
  }


@pytest.fixture(scope="module")
def squeezed():
  return _squeezed_prism()


def _window_value(image, pixel):
  c, r = np.round(pixel).astype(int)
  patch = image[r - WINDOW:r + WINDOW + 1, c - WINDOW:c + WINDOW + 1]
  return float(np.median(render.decode_colormap(patch)))


def test_squeezed_prism_is_hotter_at_the_pads_than_at_the_free_end(squeezed):
  nodes = render.node_values_from_elements(squeezed["obj"].tet, squeezed["von_mises"])
  with _renderer(squeezed["obj"], azimuth=90.0, elevation=-20.0) as r:
    r.set_state(positions=squeezed["positions"], hand_pose=squeezed["hand_pose"], finger_q=squeezed["finger_q"])
    r.set_colors(nodes)
    r.look_at(squeezed["positions"].mean(axis=0))
    image = r.render(show_hand=False)  # the pads would cover the patches they press
    camera = np.asarray(r._scene.camera[0].pos)
    pads = squeezed["pads"]
    near_pad = pads[np.argmin(np.linalg.norm(pads - camera, axis=1))]
    lo, hi = squeezed["lo"], squeezed["hi"]
    face_y = lo[1] if near_pad[1] < 0.5 * (lo[1] + hi[1]) else hi[1]
    contact = np.array([near_pad[0], face_y, near_pad[2]])
    free_end = np.array([lo[0] + 0.005, face_y, 0.5 * (lo[2] + hi[2])])
    pixels = r.project(np.array([contact, free_end]))
  assert np.all((pixels >= WINDOW) & (pixels < [480 - WINDOW, 360 - WINDOW]))
  at_contact, at_free_end = _window_value(image, pixels[0]), _window_value(image, pixels[1])
  # colour-map positions in [0, 1]: the patch reads well up the map, the free end near its bottom
  # (the patch value depends on the contact stiffness of the scene defaults: 0.48 with solref 0.002)
  assert at_contact > 0.4, at_contact
  assert at_free_end < 0.25, at_free_end
  assert at_contact > at_free_end + 0.2


def test_colours_follow_node_values_on_a_gradient():
  obj = load_object("prism")
  with _renderer(obj, azimuth=90.0, elevation=-10.0) as r:
    r.set_state()
    x = obj.tet.nodes[:, 0]
    r.set_colors((x - x.min()) / np.ptp(x), 1.0)  # 0 at one end, 1 at the other
    r.look_at(r.object_centre())
    image = r.render(show_hand=False)
    lo, hi = obj.tet.nodes.min(axis=0) + r.offset, obj.tet.nodes.max(axis=0) + r.offset
    y = hi[1] if r._scene.camera[0].pos[1] > 0 else lo[1]
    fractions = np.array([0.1, 0.5, 0.9])
    points = np.array([[lo[0] + f * (hi[0] - lo[0]), y, 0.5 * (lo[2] + hi[2])] for f in fractions])
    pixels = r.project(points)
  values = np.array([_window_value(image, p) for p in pixels])
  assert np.allclose(values, fractions, atol=0.12), values


def test_node_values_average_incident_elements():
  tet = TetMesh(nodes=np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 1.0]]), tets=np.array([[0, 1, 2, 3], [1, 2, 3, 4]]))
  values = render.node_values_from_elements(tet, np.array([[2.0, 4.0], [1.0, 1.0]]))
  assert np.allclose(values[0], [2.0, 3.0, 3.0, 3.0, 4.0])
  assert np.allclose(values[1], 1.0)


def test_decode_inverts_the_colour_map_under_shading():
  table = render.colormap_table("turbo", 64)
  shaded = 0.6 * table  # a face turned away from the light: same chromaticity
  assert np.allclose(render.decode_colormap(shaded, "turbo", 256), np.linspace(0, 1, 64), atol=0.03)


def test_renders_lower_the_platform_as_far_as_the_run_did(tmp_path):
  import pandas as pd

  from mjdefgrasp.analysis import grasp_renders
  from mjdefgrasp.analysis.results import ResultsDir
  from mjdefgrasp.protocol.config import PickupConfig

  def drop(run, **config):
    d = ResultsDir(path=tmp_path, table=pd.DataFrame(), run=run)
    return grasp_renders._platform_drop(d, grasp_renders.GraspRenderConfig(**config))

  assert drop({"config": {"protocol": {"pickup": {"platform_drop": 0.01}}}}) == 0.01
  assert drop({}) == drop({"config": [1]}) == PickupConfig().platform_drop  # an older or odd run.json
  assert drop({"config": {"protocol": {"pickup": {"platform_drop": 0.01}}}}, platform_drop=0.03) == 0.03
