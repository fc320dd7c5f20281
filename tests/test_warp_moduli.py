"""Several moduli in one batch by dynamic similarity (backends.warp_moduli).

The claim: the model at E_ref with every mass and force parameter times s = E_ref / E moves as the
model at E. MuJoCo C checks it in float64 to round-off, and checks that the unscaled model and the
model scaled without mj_setConst's derived quantities do not; MuJoCo Warp's CPU device checks a
two-modulus batch against each modulus's own batch, and evaluate's wiring of it.
"""

from __future__ import annotations

import dataclasses
import json

import mujoco
import numpy as np
import pytest

from mjdefgrasp import InputError
from mjdefgrasp.material import Material
from mjdefgrasp.protocol.dynamic import DynamicTest, ReorientConfig
from mjdefgrasp.scene.build import SceneConfig, build_scene

wp = pytest.importorskip("warp")
pytest.importorskip("mujoco_warp")

from mjdefgrasp.api import evaluate, warp_unit_groups  # noqa: E402
from mjdefgrasp.backends import mujoco_c  # noqa: E402
from mjdefgrasp.backends import warp as warp_backend  # noqa: E402
from mjdefgrasp.backends import warp_dynamic  # noqa: E402
from mjdefgrasp.backends import warp_efm  # noqa: E402
from mjdefgrasp.backends import warp_moduli  # noqa: E402
from mjdefgrasp.protocol.config import PickupConfig, ProtocolConfig  # noqa: E402
from test_backend_warp import CPU_ITERATIONS, CONTINUOUS, POSES, PROTOCOL, box_object  # noqa: E402
from test_backend_warp_dynamic import DYNAMIC as DIRECTION_DYNAMIC  # noqa: E402
from test_backend_warp_dynamic import SIZES  # noqa: E402  (room for the turning box's contacts: no re-run)

SOFT, STIFF = 2e5, 2e6
FINGER_FORCE = 5.0  # [N], each finger motor's control: the fingers close and press the pads' range ends
STEPS = 300


@pytest.fixture(scope="module")
def box(tmp_path_factory):
  return box_object(tmp_path_factory.mktemp("moduli"))


def _warp_model(box, young: float) -> mujoco.MjModel:
  return warp_backend.warp_spec(build_scene(box, Material(young=young))).compile()


def _trajectory(model: mujoco.MjModel) -> np.ndarray:
  """qpos [mixed units], shape (STEPS, nq): the object settling on the platform under gravity while
  the parked hand's fingers close (the C plugin stripped: native StVK, which is linear in E too)."""
  data = mujoco.MjData(model)
  fingers = [i for i in range(model.nu) if "finger" in model.actuator(i).name]
  out = []
  for _ in range(STEPS):
    data.ctrl[fingers] = FINGER_FORCE
    mujoco.mj_step(model, data)
    out.append(data.qpos.copy())
  return np.array(out)


def test_scaled_model_moves_as_the_model_at_that_modulus(box):
  stiff = _trajectory(_warp_model(box, STIFF))
  soft_model = _warp_model(box, SOFT)
  scaled = _trajectory(warp_moduli.scaled_model(soft_model, SOFT / STIFF))
  unscaled = _trajectory(soft_model)
  # scaled without the derived quantities (inverse weights, subtree masses, acc0, MuJoCo's dof_M0)
  underived = soft_model.__copy__()
  for name in warp_moduli.SCALED_FIELDS:
    getattr(underived, name)[...] *= SOFT / STIFF
  missing = _trajectory(underived)
  print(f"max |qpos - qpos at {STIFF:g} Pa| over {STEPS} steps: scaled {np.abs(scaled - stiff).max():.3g},"
        f" unscaled {np.abs(unscaled - stiff).max():.3g}, scaled without mj_setConst {np.abs(missing - stiff).max():.3g}")
  assert np.abs(scaled - stiff).max() < 1e-10  # float64 round-off
  assert np.abs(unscaled - stiff).max() > 1e-6  # the object sags differently at the other modulus
  assert np.abs(missing - stiff).max() > 1e-6


def test_refuses_what_the_scaling_does_not_cover(box):
  model = _warp_model(box, SOFT)
  with pytest.raises(InputError, match="scale"):
    warp_moduli.scaled_model(model, 0.0)
  absolute = model.__copy__()
  absolute.geom_solref[0] = (-1e4, -10.0)  # MuJoCo's direct stiffness and damping: not scale-free
  with pytest.raises(InputError, match="geom_solref"):
    warp_moduli.scaled_model(absolute, 0.5)


@pytest.fixture(scope="module")
def units(box):
  return [warp_backend.prepare(build_scene(box, Material(young=e)), PROTOCOL) for e in (SOFT, STIFF)]


def test_members_pick_the_middle_modulus_and_refuse_other_materials(box, units):
  members = warp_moduli.Members.stacked(units, [2, 3], reference=0)
  np.testing.assert_array_equal(members.of_world, [0, 0, 1, 1, 1])
  np.testing.assert_allclose(members.scale(), [1, 1, 0.1, 0.1, 0.1])
  assert warp_moduli.Members.stacked(units + [units[0]], [1, 1, 1]).reference == 0  # 2e5 is nearest the mean
  other = warp_backend.prepare(build_scene(box, Material(young=STIFF, poisson=0.4)), PROTOCOL)
  with pytest.raises(InputError, match="one object, protocol and material"):
    warp_moduli.Members.stacked([units[0], other], [1, 1])


def test_one_batch_of_two_moduli_matches_each_modulus_alone(units):
  run = lambda scene, poses: warp_backend.simulate_pickup_batch(  # noqa: E731
    scene, poses, PROTOCOL, device="cpu", chunk_steps=50, iterations=CPU_ITERATIONS
  )
  alone = [run(u, POSES).results for u in units]
  members = warp_moduli.Members.stacked(units, [len(POSES)] * 2, reference=0)
  shared = run(members, np.vstack([POSES, POSES]))
  assert shared.report.nworld == 2 * len(POSES)
  together = [shared.results[: len(POSES)], shared.results[len(POSES):]]
  for k in range(2):
    assert [r.status for r in together[k]] == [r.status for r in alone[k]]
  # the reference modulus's worlds are the same computation as its own batch's
  for a, b in zip(alone[0], together[0]):
    for name in CONTINUOUS:
      np.testing.assert_allclose(getattr(b, name), getattr(a, name), rtol=1e-6)
  # the scaled ones differ by float32 rounding grown through an unconverged solve (cap 50): at
  # 2e6 Pa a 7 µm deformation moves by about 6 % (the scene's own solver settings move it as much)
  relative = [abs(getattr(b, name) - getattr(a, name)) / max(abs(getattr(a, name)), 1e-12)
              for a, b in zip(alone[1], together[1]) for name in CONTINUOUS
              if np.isfinite(getattr(a, name)) and np.isfinite(getattr(b, name))]
  assert relative and np.median(relative) < 0.1
  # stresses scale with E: the 2e6 Pa worlds' are theirs, not the reference modulus's
  stresses = [(a.stress_max, b.stress_max) for a, b in zip(alone[1], together[1]) if np.isfinite(a.stress_max)]
  assert stresses and all(abs(b / a - 1) < 0.2 for a, b in stresses)


def test_unit_groups_keep_stiff_moduli_apart():
  config = SceneConfig()
  names = ["a", "b", "c", "d"]
  materials = [Material(young=e) for e in (2e4, 2e5, 2e9, 2e6)]
  assert warp_unit_groups(names, materials, config, shared=True) == [["a", "b", "d"], ["c"]]
  assert warp_unit_groups(names, materials, config, shared=False) == [["a"], ["b"], ["c"], ["d"]]
  assert warp_unit_groups(["c"], [materials[2]], config, shared=True) == [["c"]]


def test_evaluate_shares_the_batch_and_saves_each_modulus(tmp_path):
  from test_backend_choice import _box_and_grasps

  path, grasps = _box_and_grasps(tmp_path)
  kwargs = dict(young=(SOFT, STIFF), grasps=grasps, tests="pickup", jobs=1, progress=False, backend="warp",
                device="cpu", scene_config=SceneConfig(iterations=50),
                protocol=ProtocolConfig(pickup=PickupConfig(hold_time=0.1, platform_drop=0.01)))
  shared = evaluate(path, out=tmp_path / "shared", **kwargs).sort_values(["young", "grasp_id"]).reset_index(drop=True)
  apart = evaluate(path, out=tmp_path / "apart", warp_shared_moduli=False, **kwargs)
  apart = apart.sort_values(["young", "grasp_id"]).reset_index(drop=True)
  assert list(shared.status) == list(apart.status) and set(shared.young) == {SOFT, STIFF}
  assert shared.status.iloc[0] == "ok"
  # the dynamic tests did not run: their cells are missing, never 0
  for column in ("linear_instability", "angular_instability", "deformation_controllability"):
    assert shared[column].isna().all(), column
  ok = shared.status == "ok"
  np.testing.assert_allclose(shared.stress_max[ok], apart.stress_max[ok], rtol=0.2)
  run = json.loads((tmp_path / "shared" / "run.json").read_text())
  assert run["config"]["warp_shared_moduli"] == [2]
  assert run["warp_efm"] == warp_efm.DEFAULT  # the backend's default forms ran
  assert "warp_shared_moduli" not in json.loads((tmp_path / "apart" / "run.json").read_text())["config"]


@pytest.mark.parametrize("model", ["corotational", "stvk", "neohookean"])
def test_stress_of_a_shape_is_linear_in_young(box, model):
  # what lets a shared batch report each world's stresses from the reference modulus's
  from mjdefgrasp.elasticity.constitutive import reference_shape
  from mjdefgrasp.backends import warp_stress

  rng = np.random.default_rng(3)
  nodes = box.tet.nodes[None] + rng.normal(scale=2e-3, size=(2,) + box.tet.nodes.shape)  # two deformed states
  states = wp.array(nodes.astype(np.float32), dtype=wp.vec3, device="cpu")
  shape = reference_shape(box.tet)
  with wp.ScopedDevice("cpu"):
    soft = warp_stress.element_von_mises(Material(model=model, young=SOFT), shape, states)
    stiff = warp_stress.element_von_mises(Material(model=model, young=STIFF), shape, states)
    other = warp_stress.element_von_mises(Material(model=model, young=STIFF, poisson=0.45), shape, states)
  finite = np.isfinite(soft)
  assert finite.mean() > 0.9
  np.testing.assert_allclose(stiff[finite], soft[finite] * STIFF / SOFT, rtol=1e-9)
  assert not np.allclose(other[finite], soft[finite] * STIFF / SOFT, rtol=1e-3)  # not at another Poisson's ratio


# -- the dynamic tests' direction batches ------------------------------------------------------
# A short reorientation (one recorded angle, 22.5°) keeps the CPU device's turning cheap; the
# scaling under test is per world and does not depend on how far the hand turns.
DYNAMIC = dataclasses.replace(DIRECTION_DYNAMIC, reorient=ReorientConfig(angles=(np.pi / 8,)))
DIRECTIONS = [0, 8]


@pytest.fixture(scope="module")
def c_forks(units):
  """MuJoCo C's (acceleration fork, reorientation fork) of POSES[0] at each of SOFT and STIFF."""
  forks = []
  for unit in units:
    result, acceleration, reorient = mujoco_c.run_grasp(
      unit.grasp, POSES[0], pickup=True, acceleration_fork=True, reorient_fork=True, dynamic=DYNAMIC)
    assert acceleration is not None and reorient is not None, result.failure_reason
    forks.append((acceleration, reorient))
  return forks


@pytest.mark.parametrize("test", [DynamicTest.ANGULAR, DynamicTest.REORIENT], ids=["angular", "reorient"])
def test_direction_batch_of_two_moduli_matches_each_modulus_alone(units, c_forks, test):
  forks = [f[0] if test is DynamicTest.ANGULAR else f[1] for f in c_forks]
  run = lambda scene, forks: warp_dynamic.run_direction_batch(  # noqa: E731
    scene, forks, test, PROTOCOL, dynamic=DYNAMIC, device="cpu", directions=DIRECTIONS, iterations=CPU_ITERATIONS,
    sizes=SIZES,
  )[0]
  alone = [run(unit, [fork])[0] for unit, fork in zip(units, forks)]
  together = run(warp_moduli.Members.stacked(units, [1, 1], reference=0), forks)
  if test is DynamicTest.ANGULAR:
    accelerations = np.array([[[r[k].failure_acceleration for k in DIRECTIONS] for r in pair] for pair in (alone, together)])
    print(f"angular failure accelerations [rad/s²], per modulus and direction: alone {accelerations[0].tolist()},"
          f" shared {accelerations[1].tolist()}")
    # the grasps fail within the ramp (none at its cap), so a wrongly scaled grip would show
    assert not any(r[k].timed_out for pair in (alone, together) for r in pair for k in DIRECTIONS)
    np.testing.assert_allclose(accelerations[1, 0], accelerations[0, 0], rtol=1e-6)  # the reference unit's own computation
    np.testing.assert_allclose(accelerations[1, 1], accelerations[0, 1], rtol=0.15)  # float32, scaled
    return
  peaks = np.array([[[np.nanmax(r[k].stresses) for k in DIRECTIONS] for r in pair] for pair in (alone, together)])
  deformations = np.array([[[np.nanmax(r[k].deformation) for k in DIRECTIONS] for r in pair] for pair in (alone, together)])
  print(f"reorientation peak von Mises [Pa], per modulus and direction: alone {peaks[0].tolist()}, shared {peaks[1].tolist()};"
        f" deformation [m] alone {deformations[0].tolist()}, shared {deformations[1].tolist()}")
  assert not any(r[k].failure_reason for pair in (alone, together) for r in pair for k in DIRECTIONS)
  np.testing.assert_allclose(peaks[1, 0], peaks[0, 0], rtol=1e-5)
  np.testing.assert_allclose(deformations[1, 0], deformations[0, 0], rtol=1e-5)
  # the scaled worlds report their own modulus's stresses (times E / E_ref), not the reference's:
  # left unscaled they would be ~10 × too small
  np.testing.assert_allclose(peaks[1, 1], peaks[0, 1], rtol=0.2)
  np.testing.assert_allclose(deformations[1, 1], deformations[0, 1], rtol=0.2)
