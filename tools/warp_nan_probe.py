"""Where a Warp grasp first turns non-finite: one pickup world stepped with a host check per step.

The Warp backend marks a world whose state turns NaN as `sim_failed` ("non-finite state"); this
tool finds the step and the stage. It builds the scene as `mjdefgrasp.evaluate` does, runs grasp
--index of --grasps (a grasp file, e.g. tools/parity_warp.py's grasps.npy) through the pickup
batch, one world, and after every step checks the state on the host. At the first non-finite
step it prints the largest speed of the step before, which Data arrays hold NaN/inf, whether the constraint rows' inputs (Jacobian,
D, aref) were finite when the solver produced non-finite forces, and the contacts of those rows
(geoms or flex element/vertex, distance, normal, point, and each element's size and vertices
as the step's collision saw them), then stops.

  PYTHONPATH=. python tools/warp_nan_probe.py --grasps .parity/prism50/grasps.npy --index 3 \
      [--object prism] [--young 2e5] [--tolerance 1e-4] [--iterations 100] [--device cpu]
"""

from __future__ import annotations

import argparse
import pathlib
import sys

import mujoco
import numpy as np

REPO = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from mjdefgrasp.backends import warp as warp_backend  # noqa: E402
from mjdefgrasp.grasps.io import load_grasps  # noqa: E402
from mjdefgrasp.material import Material  # noqa: E402
from mjdefgrasp.mesh.source import load_object  # noqa: E402
from mjdefgrasp.protocol.config import ProtocolConfig  # noqa: E402
from mjdefgrasp.scene.build import SceneConfig, build_scene  # noqa: E402
from mjdefgrasp.tetra.mesher import TetraConfig  # noqa: E402
from mjdefgrasp.tetra.tetmesh import signed_volumes  # noqa: E402

STATE = ("qpos", "qvel", "qacc", "qfrc_passive", "qfrc_actuator", "qfrc_smooth", "qfrc_constraint", "ctrl", "flexvert_xpos")


class _Stop(Exception):
  pass


def _jacobian_rows(d, nefc: int) -> np.ndarray:
  """The Jacobian entries of the step's nefc rows (dense or sparse storage; later rows are stale)."""
  j = d.efc.J.numpy()[0]
  if j.shape[0] > 1:  # dense: (njmax_pad, nv_pad)
    return j[:nefc]
  end = int(d.efc.J_rowadr.numpy()[0, nefc - 1] + d.efc.J_rownnz.numpy()[0, nefc - 1]) if nefc else 0
  return j[0, :end]


def _report(d, model, step: int, bad: list[str]) -> None:
  """bad: the STATE arrays that turned non-finite."""
  nefc = int(d.nefc.numpy()[0])
  force = d.efc.force.numpy()[0, :nefc]
  rows = np.flatnonzero(~np.isfinite(force))
  print(f"step {step}, t = {float(d.time.numpy()[0]):.4f} s: non-finite {bad}; solver iterations"
        f" {int(d.solver_niter.numpy()[0])}; {len(rows)} of {nefc} constraint forces non-finite")
  inputs = {name: getattr(d.efc, name).numpy()[0] for name in ("D", "aref", "pos", "vel")}
  for name, values in inputs.items():
    print(f"  efc.{name} finite over all rows: {bool(np.all(np.isfinite(values[:nefc])))}")
  print(f"  efc.J finite over the step's rows: {bool(np.all(np.isfinite(_jacobian_rows(d, nefc))))}")
  types = d.efc.type.numpy()[0, :nefc]
  kinds = {mujoco.mjtConstraint(int(t)).name: int(np.count_nonzero(types[rows] == t)) for t in np.unique(types[rows])}
  print(f"  non-finite rows by type: {kinds}")
  ncon = int(d.nacon.numpy()[0])
  address = d.contact.efc_address.numpy()[:ncon]
  hit = [c for c in range(ncon) if np.any(np.isin(address[c][address[c] >= 0], rows))]
  geom, flex, elem, vert = (getattr(d.contact, k).numpy()[:ncon] for k in ("geom", "flex", "elem", "vert"))
  dist, frame, pos = d.contact.dist.numpy()[:ncon], d.contact.frame.numpy()[:ncon], d.contact.pos.numpy()[:ncon]
  print(f"  {len(hit)} of {ncon} contacts feed those rows:")
  names = {g: mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g) for g in np.unique(geom[hit]) if g >= 0} if hit else {}
  print(f"    geoms among them: {names}; kinds: {sorted({('elem' if e.max() >= 0 else 'vert') for e in elem[hit]})}")
  print(f"    positions finite: {bool(np.all(np.isfinite(pos[hit])))}, frames finite: {bool(np.all(np.isfinite(frame[hit])))},"
        f" distances finite: {bool(np.all(np.isfinite(dist[hit])))}")
  dim = model.flex_dim.tolist()
  # The step integrates after its collision, so its vertex positions are still the ones the
  # collision saw (finite, or the state check would have named flexvert_xpos).
  vertices = d.flexvert_xpos.numpy()[0]
  bad_point = ~np.all(np.isfinite(pos), axis=1)
  # contacts with a non-finite point first: a finite frame and distance with a NaN point is the
  # narrowphase's doing, not the solver's
  hit.sort(key=lambda c: not bad_point[c])
  print(f"    {int(np.count_nonzero(bad_point[hit]))} of them with a non-finite point")
  for c in hit[:6]:
    normal = frame[c][0]
    print(f"    contact {c}: geom {geom[c].tolist()} flex {flex[c].tolist()} elem {elem[c].tolist()} vert {vert[c].tolist()}"
          f" dist {dist[c]:.3g} m |normal| {np.linalg.norm(normal):.4f} pos {np.array2string(pos[c], precision=5)}")
    for side in range(2):
      f, e = int(flex[c][side]), int(elem[c][side])
      if f < 0 or e < 0:
        continue
      k = dim[f] + 1
      start = model.flex_elemdataadr[f] + e * k
      ids = model.flex_vertadr[f] + model.flex_elem[start : start + k]
      x = vertices[ids]
      edges = np.linalg.norm(x[:, None] - x[None], axis=-1)[np.triu_indices(k, 1)]
      volume = abs(float(signed_volumes(x, np.arange(4)[None])[0])) if k == 4 else float("nan")
      print(f"      flex {f} element {e} vertices {ids.tolist()}: edges {edges.min():.3g}-{edges.max():.3g} m,"
            f" volume {volume:.3g} m^3, contact point's distance to the element's centroid {np.linalg.norm(pos[c] - x.mean(0)):.3g} m")
      if bad_point[c]:  # enough to rebuild the pair outside this scene
        g = int(geom[c][1 - side])
        print(f"      element vertices [m] {np.array2string(x, precision=9, separator=', ')}")
        print(f"      geom {g}: type {mujoco.mjtGeom(int(model.geom_type[g])).name} size {model.geom_size[g].tolist()}"
              f" pos {d.geom_xpos.numpy()[0, g].tolist()} xmat {d.geom_xmat.numpy()[0, g].reshape(-1).tolist()}")


def main() -> None:
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--grasps", type=pathlib.Path, required=True, help="grasp file (.npy/.h5/.csv, mesh frame)")
  parser.add_argument("--index", type=int, default=0, help="which grasp of the file")
  parser.add_argument("--object", default="prism")
  parser.add_argument("--young", type=float, default=2e5)
  parser.add_argument("--tolerance", type=float, default=None, help="Warp solver tolerance (default: the scene's)")
  parser.add_argument("--iterations", type=int, default=None, help="Warp solver iteration cap (default: the scene's)")
  parser.add_argument("--device", default="cpu", choices=["cpu", "cuda"])
  args = parser.parse_args()
  poses = load_grasps(args.grasps).poses
  if not 0 <= args.index < len(poses):
    sys.exit(f"warp_nan_probe: --index must be in [0, {len(poses)}), got {args.index}")
  scene = build_scene(load_object(args.object, tetra=TetraConfig()), Material(young=args.young), config=SceneConfig())
  protocol = ProtocolConfig()
  prepared = warp_backend.prepare(scene, protocol)
  step = warp_backend._Batch._step
  count, speed = [0], [0.0]  # steps taken; the largest |qvel| [m/s or rad/s] of the last finite step

  def checked_step(batch, check: bool) -> None:
    step(batch, check)
    count[0] += 1
    state = {name: getattr(batch.d, name).numpy() for name in STATE}
    bad = [name for name, values in state.items() if not np.all(np.isfinite(values))]
    if bad:
      print(f"step {count[0] - 1}: every state array finite, largest |qvel| {speed[0]:.3g}")
      _report(batch.d, prepared.model, count[0], bad)
      raise _Stop
    speed[0] = float(np.abs(state["qvel"]).max())

  warp_backend._Batch._step = checked_step  # host checks per step: this tool only, never the backend
  try:
    outcome = warp_backend.simulate_pickup_batch(
      prepared, poses[args.index : args.index + 1], protocol, device=args.device,
      chunk_steps=warp_backend.CHECK_EVERY, capture_graph=False, tolerance=args.tolerance, iterations=args.iterations,
    )
  except _Stop:
    return
  finally:
    warp_backend._Batch._step = step
  result = outcome.results[0]
  print(f"no non-finite state in {count[0]} steps: {result.status.value} {result.failure_reason or ''}")


if __name__ == "__main__":
  main()
