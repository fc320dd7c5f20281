"""Why the scene's solver and contact defaults: the held prism's sinking and step rate per setting.

  python tools/bench_contact.py [--young 2e5 2e9] [--hold 1.0]

For each modulus and solver (CG, Newton) and for the old soft contacts vs the defaults: squeeze the
prism with the centred top-down grasp, lower the platform, hold, and print the object's sinking
on the pads [mm per simulated s], the finger-force mismatch and steps per wall second.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from mjdefgrasp import Material
from mjdefgrasp.backends import mujoco_c
from mjdefgrasp.mesh.source import load_object
from mjdefgrasp.protocol.config import PickupConfig, ProtocolConfig
from mjdefgrasp.scene.build import SceneConfig, build_scene

CENTRED = np.r_[0.0, 0.0, 0.106, 0.0, 0.70710678, 0.70710678, 0.0]
SOFT = dict(impratio=10.0, contact_solref=(0.005, 1.0), contact_solimp=(0.95, 0.99, 0.001, 0.5, 2.0))


def _measure(young: float, solver: str, contact: str, hold: float) -> str:
  config = SceneConfig(solver=solver, **(SOFT if contact == "soft" else {}))
  gm = mujoco_c.prepare(build_scene(load_object("prism"), Material(young=young), config=config),
                        ProtocolConfig(pickup=PickupConfig(hold_time=hold)))
  started = time.perf_counter()
  result = mujoco_c.run_pickup(gm, CENTRED)
  wall = time.perf_counter() - started
  return (f"E {young:8.0e}  {solver:6s}  {contact:7s}  {result.status.value:8s}  sinking {1e3 * result.pickup_slip / hold:6.3f} mm/s"
          f"  steps/s {result.sim_time / gm.model.opt.timestep / wall:6.0f}  F at force {result.gripper_force_at_force:.3f} N")


def main() -> None:
  parser = argparse.ArgumentParser(description=__doc__)
  parser.add_argument("--young", type=float, nargs="+", default=[2e5, 2e9])
  parser.add_argument("--hold", type=float, default=1.0, help="hold time [s]")
  args = parser.parse_args()
  for young in args.young:
    for solver in ("CG", "Newton"):
      for contact in ("soft", "default"):
        print(_measure(young, solver, contact, args.hold), flush=True)


if __name__ == "__main__":
  main()
