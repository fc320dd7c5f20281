"""The hand as oriented boxes in the hand frame, for the sampler's collision checks.

Hand frame (mjdefgrasp/hand/geometry.py): origin at the palm's back face, +z approach, +x closing.
A pad's contact face sits at x = ±q, the pad behind it, the finger body behind the pad; the palm
spans z ∈ [0, finger_base_z].
"""

from __future__ import annotations

import enum

import numpy as np

from mjdefgrasp.hand.geometry import HandGeometry


class HandBox(enum.IntEnum):
  """Box order along the K axis of hand_boxes()."""

  PALM = 0
  PAD_NEG = 1  # pad of the finger on the hand's -x side
  PAD_POS = 2
  FINGER_NEG = 3  # finger body behind the -x pad
  FINGER_POS = 4


NUM_BOXES = len(HandBox)


def hand_boxes(geometry: HandGeometry, half_width: np.ndarray, *, clearance: float,
               sweep: bool) -> tuple[np.ndarray, np.ndarray]:
  """Hand boxes for grasps whose contacts are half_width [m] (shape (M,)) either side of x = 0.

  Every box is grown by `clearance` [m]; the pads' contact faces start at half_width + clearance.
  With sweep=False the fingers stand at that opening. With sweep=True each pad and finger box
  covers the whole path from the full opening (max_travel) in to that opening, so a pose passes
  only if the fingers can close from fully open to the contacts without touching the object first.

  Returns:
    centres: box centres in the hand frame [m], shape (M, NUM_BOXES, 3).
    half_sizes: box half extents [m], shape (M, NUM_BOXES, 3).
  """
  g = geometry
  a = np.asarray(half_width, dtype=np.float64).reshape(-1) + clearance
  m = a.shape[0]
  lo = np.zeros((m, NUM_BOXES, 3))
  hi = np.zeros((m, NUM_BOXES, 3))

  palm = np.asarray(g.palm_half_size, dtype=np.float64)
  lo[:, HandBox.PALM] = (-palm[0] - clearance, -palm[1] - clearance, -clearance)
  hi[:, HandBox.PALM] = (palm[0] + clearance, palm[1] + clearance, 2.0 * palm[2] + clearance)

  # Contact-face positions the fingers occupy: just the grasp's, or everything out to fully open.
  face_out = np.maximum(g.max_travel, a) if sweep else a
  pad_inner = a
  pad_outer = face_out + g.pad_thickness + clearance
  body_inner = a + g.pad_thickness
  body_outer = face_out + g.pad_thickness + g.finger_thickness + clearance
  pad_z = (g.distal_edge_z - g.pad_length - clearance, g.distal_edge_z + clearance)
  body_z = (g.finger_base_z, g.distal_edge_z + clearance)
  pad_y = 0.5 * g.pad_width + clearance
  body_y = 0.5 * g.finger_width + clearance
  for box, inner, outer, y, z in (
      (HandBox.PAD_POS, pad_inner, pad_outer, pad_y, pad_z),
      (HandBox.FINGER_POS, body_inner, body_outer, body_y, body_z),
  ):
    lo[:, box, 0], hi[:, box, 0] = inner, outer
    lo[:, box, 1], hi[:, box, 1] = -y, y
    lo[:, box, 2], hi[:, box, 2] = z
    mirror = HandBox(box - 1)  # the -x twin
    lo[:, mirror, 0], hi[:, mirror, 0] = -outer, -inner
    lo[:, mirror, 1:], hi[:, mirror, 1:] = lo[:, box, 1:], hi[:, box, 1:]
  return 0.5 * (lo + hi), 0.5 * (hi - lo)
