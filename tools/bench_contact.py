"""Why the scene's solver and contact defaults: the held prism's sinking and step rate per setting.

  python tools/bench_contact.py [--young 2e5 2e9] [--hold 1.0] [--tolerances 1e-6 1e-5 1e-4]

For each modulus and solver (CG, Newton) and for the old soft contacts vs the defaults: squeeze the
prism with the centred top-down grasp, lower the platform, hold, and print the object's sinking
on the pads [mm per simulated s], the finger-force mismatch and steps per wall second. With
--tolerances, also the scene's solver (default contacts) at each solver tolerance, with the
pickup metrics, to show what a looser tolerance buys and costs.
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


def _measure(young: float, solver: str, contact: str, hold: float, tolerance: float | None = None) -> str:
  extra = {} if tolerance is None else {"tolerance": tolerance}
  config = SceneConfig(solver=solver, **(SOFT if contact == "soft" else {}), **extra)
  gm = mujoco_c.prepare(build_scene(load_object("prism"), Material(young=young), config=config),
                        ProtocolConfig(pickup=PickupConfig(hold_time=hold)))
  started = time.perf_counter()
  result = mujoco_c.run_pickup(gm, CENTRED)
  wall = time.perf_counter() - started
  line = (f"E {young:8.0e}  {solver:6s}  {contact:7s}  {result.status.value:8s}  sinking {1e3 * result.pickup_slip / hold:6.3f} mm/s"
          f"  steps/s {result.sim_time / gm.model.opt.timestep / wall:6.0f}  F at force {result.gripper_force_at_force:.3f} N")
  if tolerance is not None:
    line += (f"  tolerance {tolerance:.0e}: stress_max {result.stress_max:.4g} Pa, deformation_max"
             f" {1e3 * result.deformation_max:.4g} mm")
  return line


def main() -> None:
  parser = argparse.ArgumentParser(description=__doc__)
  parser.add_argument("--young", type=float, nargs="+", default=[2e5, 2e9])
  parser.add_argument("--hold", type=float, default=1.0, help="hold time [s]")
  parser.add_argument("--tolerances", type=float, nargs="*", default=[], help="also sweep the solver tolerance")
  args = parser.parse_args()
  for young in args.young:
    for solver in ("CG", "Newton"):
      for contact in ("soft", "default"):
        print(_measure(young, solver, contact, args.hold), flush=True)
    for tolerance in args.tolerances:
      print(_measure(young, "auto", "default", args.hold, tolerance), flush=True)


if __name__ == "__main__":
  main()
