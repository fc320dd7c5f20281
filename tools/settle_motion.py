"""How each object moves on the platform while it settles, and where its simulated mass sits.

Grasp poses reach the world through a translation only, so an object that rolls or topples while
it settles is grasped where its poses were not sampled. For each object (default: the nine
primitives) and Young's modulus (default: the paper's four) this prints

- the motion over the protocol's settle (`ProtocolConfig().settle`, `GraspModel.settle`): the
  rigid turn [deg], the horizontal slide [mm] and the largest node speed at its end [m/s]; where
  the settle check refuses the object (`protocol.settle.refusal`: toppled, rolled away or still
  moving), its message, and the motion over the settling time alone;
- the same motion, from where the object was placed, after `--longer` more seconds with the hand
  still parked: where the object goes if it is left alone;

and the offset of the flex's centre of mass from the volume centroid of its tetrahedra [mm], as
simulated (lumped vertex masses, `scene.load.lump_node_masses`: zero to rounding) and, once per
object, as MuJoCo's flexcomp `mass` alone would put it (every vertex the same share, so the mass
follows fTetWild's node density, not the volume).

  python tools/settle_motion.py [OBJECT ...] [--young 2e4 2e5 2e6 2e9] [--longer 1.7] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import math
import pathlib

import mujoco
import numpy as np

from mjdefgrasp.backends import mujoco_c
from mjdefgrasp.errors import InputError
from mjdefgrasp.material import PAPER_MODULI, Material
from mjdefgrasp.mesh import primitives
from mjdefgrasp.mesh.source import load_object
from mjdefgrasp.protocol import settle
from mjdefgrasp.protocol.config import ProtocolConfig, SettleConfig
from mjdefgrasp.scene.build import build_scene
from mjdefgrasp.tetra.tetmesh import TetMesh


def mass_offset(tet: TetMesh, node_mass: np.ndarray | None = None) -> np.ndarray:
  """Centre of `node_mass` [kg] (n,) (default: equal shares) minus the volume centroid of the
  tetrahedra [m], shape (3,) (a node's quarter share of each incident element puts the centre at
  the volume centroid)."""
  share = tet.lumped_node_volumes()
  weights = np.ones(tet.num_nodes) if node_mass is None else node_mass
  return weights @ tet.nodes / weights.sum() - share @ tet.nodes / share.sum()


# The settle over its time alone, refused for nothing: the motion of an object the check refuses.
UNCHECKED = ProtocolConfig(settle=SettleConfig(max_speed=math.inf, max_turn=math.inf, max_slide=math.inf))


def left_alone(gm: mujoco_c.GraspModel, seconds: float) -> settle.SettleMotion:
  """The motion from where the object was placed after `seconds` more [s] from the settled state."""
  data = mujoco.MjData(gm.model)
  mujoco.mj_setState(gm.model, data, gm.settled_state, mujoco_c._STATE)
  mujoco.mj_forward(gm.model, data)
  steps = int(round(seconds / gm.model.opt.timestep))
  return mujoco_c.step_measuring_motion(
    gm.model, data, steps, placed=gm.reference.nodes + gm.offset, nodes=lambda: mujoco_c.node_positions(gm, data)
  )


def _text(motion: settle.SettleMotion) -> str:
  return (f"turned {math.degrees(motion.turn):6.2f} deg, slid {1e3 * motion.slide:6.2f} mm,"
          f" nodes at {motion.speed:.3f} m/s")


def main() -> None:
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("objects", nargs="*", help="primitive names or mesh files (default: the nine primitives)")
  parser.add_argument("--young", type=float, nargs="+", default=list(PAPER_MODULI), help="Young's moduli [Pa]")
  parser.add_argument("--longer", type=float, default=1.7, help="further settling after the protocol's [s]")
  parser.add_argument("--json", type=pathlib.Path, default=None, help="also write the figures here")
  args = parser.parse_args()
  protocol = ProtocolConfig()
  rows = []
  for name in args.objects or list(primitives.PRIMITIVES):
    obj = load_object(name)
    offset = mass_offset(obj.tet)
    print(f"{obj.name}: {obj.tet.num_nodes} nodes; flexcomp's equal-vertex-mass centre minus volume centroid"
          f" {np.round(1e3 * offset, 2).tolist()} mm (|{1e3 * np.linalg.norm(offset):.2f}| mm)", flush=True)
    for young in args.young:
      scene = build_scene(obj, Material(young=young))
      try:
        gm, refused = mujoco_c.prepare(scene, protocol), None
      except InputError as exc:
        gm, refused = mujoco_c.prepare(scene, UNCHECKED), str(exc)
        print(f"  refused: {refused}", flush=True)
      later = left_alone(gm, args.longer)
      simulated = mass_offset(obj.tet, gm.node_mass)
      print(f"  E={young:<6g} Pa  after {gm.settle.time:.3f} s: {_text(gm.settle)};"
            f"  after {later.time:.1f} s: {_text(later)};"
            f"  simulated centre of mass off the centroid by {1e3 * np.linalg.norm(simulated):.1e} mm", flush=True)
      rows.append({"object": obj.name, "young": young, "equal_share_mass_offset_m": offset.tolist(),
                   "simulated_mass_offset_m": simulated.tolist(),
                   "settle": vars(gm.settle), "left_alone": vars(later), "refused": refused})
  if args.json is not None:
    args.json.write_text(json.dumps(rows, indent=1) + "\n")


if __name__ == "__main__":
  main()
