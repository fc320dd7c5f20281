"""MuJoCo C vs MuJoCo Warp on one box-vs-tetrahedron contact: the pair behind a Warp-only divergence.

`tools/warp_nan_probe.py` traced prism grasp 3's non-finite state on Warp's CPU device to one
contact between the platform (a box) and one tetrahedron of the object: finite distance, zero
normal, NaN point. This tool rebuilds only that pair (the element's four vertices as the probe
printed them for the failing step's collision, the platform's size and pose, the flex radius and CCD
settings of the scene) in a two-geom model, and prints the contacts MuJoCo C and MuJoCo Warp
find for it and for small moves of the element. A Warp contact whose distance or normal
disagrees with C's (the reference: float64, its own convex collider), or whose point is not on
the element, is flagged. Warp runs the cases at the scene's collider tolerance (the bug; or at
each --warp-ccd-tolerance) and through the backend's `put_warp_model`, whose float32 floor
(WARP_CCD_TOLERANCE) avoids it.

  PYTHONPATH=. python tools/warp_ccd_repro.py [--device cpu|cuda] [--warp-ccd-tolerance 1e-6 1.5e-6 2e-6 1e-5]
"""

from __future__ import annotations

import argparse
import pathlib
import sys

import mujoco
import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))

# Recorded by warp_nan_probe.py (grasp 3 of .parity/prism50, cap 100, tolerance 1e-4), step 455 as its collision saw it:
# flex element 1456's vertices [m] and the platform geom; radius and CCD settings are the scene's.
ELEMENT = np.array([
  [-0.003766743, 0.014995785, 0.008748498],
  [-0.002575207, 0.014994678, 0.000408684],
  [0.001024087, 0.005708783, 0.000410343],
  [0.004626833, 0.014997117, 0.008233458],
])
PLATFORM_HALF_SIZE = (0.12, 0.12, 0.01)  # [m]
PLATFORM_Z = -0.010058993473649025  # [m] box centre
FLEX_RADIUS = 0.0005  # [m]
CCD_ITERATIONS, CCD_TOLERANCE = 35, 1e-6
# Where an edge of the element lies flat on the box face every point of it is a valid witness
# (C and Warp may pick different ones), so a Warp point only has to lie on the element: inside
# its box, grown by the flex radius and this tolerance.
POINT_TOLERANCE = 1e-4  # [m]
NORMAL_TOLERANCE = np.deg2rad(1.0)  # [rad] between C's and Warp's contact normals
# [m] between C's and Warp's distances (float32 against float64): the Warp collider's own
# tolerance, at least 1 um
DISTANCE_TOLERANCE = 1e-6


def _model(vertices: np.ndarray) -> mujoco.MjModel:
  points = " ".join(f"{v:.9f}" for v in vertices.ravel())
  xml = f"""
<mujoco>
  <option ccd_iterations="{CCD_ITERATIONS}" ccd_tolerance="{CCD_TOLERANCE}"/>
  <worldbody>
    <geom name="platform" type="box" size="{' '.join(map(str, PLATFORM_HALF_SIZE))}" pos="0 0 {PLATFORM_Z!r}"/>
    <flexcomp name="object" type="direct" dim="3" radius="{FLEX_RADIUS}" point="{points}" element="0 1 2 3">
      <contact selfcollide="none"/>
    </flexcomp>
  </worldbody>
</mujoco>"""
  return mujoco.MjModel.from_xml_string(xml)


def _c_contacts(d: mujoco.MjData) -> list[tuple[float, np.ndarray, np.ndarray]]:
  return [(float(c.dist), c.pos.copy(), c.frame[:3].copy()) for c in d.contact[: d.ncon]]


def _warp_contacts(
  m: mujoco.MjModel, d: mujoco.MjData, device: str, *, ccd_tolerance: float | None = None,
) -> list[tuple[float, np.ndarray, np.ndarray]]:
  """Warp's contacts for the same state as C's forward pass d: through the Warp backend's
  put_warp_model (its float32 collider tolerance), or plain put_model at `ccd_tolerance` [m]."""
  import mujoco_warp as mjw
  import warp as wp

  from mjdefgrasp.backends import warp as warp_backend

  with wp.ScopedDevice(device):
    if ccd_tolerance is None:
      mw = warp_backend.put_warp_model(m)
    else:
      mw = mjw.put_model(m)
      mw.opt.ccd_tolerance.fill_(ccd_tolerance)
    dw = mjw.put_data(m, d, nworld=1, nconmax=64, njmax=256)
    mjw.forward(mw, dw)
    n = int(dw.nacon.numpy()[0])
    dist, pos, frame = dw.contact.dist.numpy()[:n], dw.contact.pos.numpy()[:n], dw.contact.frame.numpy()[:n]
  return [(float(dist[i]), pos[i].astype(float), frame[i][0].astype(float)) for i in range(n)]


def _disagreements(c, w, vertices: np.ndarray, distance_tolerance: float) -> list[str]:
  """How Warp's contacts w differ from C's c (empty: they agree); distance_tolerance [m]."""
  if len(c) != len(w):
    return [f"{len(w)} Warp contacts, {len(c)} C contacts"]
  grow = FLEX_RADIUS + POINT_TOLERANCE
  low, high = vertices.min(axis=0) - grow, vertices.max(axis=0) + grow
  reasons = []
  for (cdist, _, cnormal), (wdist, wpos, wnormal) in zip(c, w):
    if not (np.all(np.isfinite(wpos)) and np.all(np.isfinite(wnormal))):
      reasons.append("non-finite Warp point or normal")
      continue
    if not (np.all(wpos >= low) and np.all(wpos <= high)):
      reasons.append("Warp point off the element")
    if abs(cdist - wdist) > distance_tolerance:
      reasons.append(f"distances differ by {abs(cdist - wdist):.3g} m")
    angle = np.rad2deg(np.arccos(np.clip(np.dot(cnormal, wnormal) / max(np.linalg.norm(wnormal), 1e-30), -1, 1)))
    if np.deg2rad(angle) > NORMAL_TOLERANCE:
      reasons.append(f"normals {angle:.1f} deg apart")
  return reasons


def _text(contacts) -> str:
  if not contacts:
    return "none"
  return "; ".join(
    f"dist {dist:.4g} m, point {np.array2string(pos, precision=6)}, normal {np.array2string(normal, precision=4)}"
    for dist, pos, normal in contacts
  )


def main() -> None:
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--device", default="cpu", choices=["cpu", "cuda"])
  parser.add_argument("--warp-ccd-tolerance", type=float, nargs="+", default=[CCD_TOLERANCE],
                      help="Warp collider tolerance(s) [m] to run the cases at besides the backend's (default: the scene's)")
  args = parser.parse_args()
  tilt = 0.05  # [rad] about x, through the element's lowest vertex
  rotation = np.array([[1, 0, 0], [0, np.cos(tilt), -np.sin(tilt)], [0, np.sin(tilt), np.cos(tilt)]])
  raised_vertex = ELEMENT.copy()
  raised_vertex[2, 2] += 2e-4
  cases = {
    "as recorded": ELEMENT,
    "moved 10 mm in x, 3 mm in y": ELEMENT + [0.01, 0.003, 0.0],
    "moved 1 mm in x": ELEMENT + [0.001, 0.0, 0.0],
    "lower edge tilted (vertex 2 up 0.2 mm)": raised_vertex,
    f"tilted {tilt} rad about x": (ELEMENT - ELEMENT[1]) @ rotation.T + ELEMENT[1],
    "raised 0.1 mm (no contact)": ELEMENT + [0.0, 0.0, 1e-4],
  }
  from mjdefgrasp.backends.warp import WARP_CCD_TOLERANCE

  summary = []
  settings = [(f"Warp at ccd_tolerance {t:g}", t, t) for t in args.warp_ccd_tolerance]
  backend_tolerance = max(CCD_TOLERANCE, WARP_CCD_TOLERANCE)  # put_warp_model's rule
  settings.append((f"Warp through the backend (ccd_tolerance {backend_tolerance:g})", None, backend_tolerance))
  for setting, given, tolerance in settings:
    print(f"\n{setting} (MuJoCo C at the scene's, {CCD_TOLERANCE:g}):")
    disagreements = 0
    for label, vertices in cases.items():
      m = _model(vertices)
      d = mujoco.MjData(m)
      mujoco.mj_forward(m, d)
      c, w = _c_contacts(d), _warp_contacts(m, d, args.device, ccd_tolerance=given)
      reasons = _disagreements(c, w, vertices, max(DISTANCE_TOLERANCE, tolerance))
      disagreements += bool(reasons)
      print(f"{label}: {'DISAGREE (' + ', '.join(reasons) + ')' if reasons else 'agree'}\n  MuJoCo C:           {_text(c)}\n  MuJoCo Warp ({args.device}): {_text(w)}")
    summary.append(f"{setting}: Warp disagrees with C on {disagreements} of {len(cases)} configurations")
  print()
  print("\n".join(summary))
  print(f"(agreeing: the same number of contacts, distances within Warp's ccd_tolerance (at least {DISTANCE_TOLERANCE * 1e6:g} um), normals within"
        f" {np.rad2deg(NORMAL_TOLERANCE):g} deg, Warp's point on the element within {POINT_TOLERANCE * 1e3:g} mm)")


if __name__ == "__main__":
  main()
