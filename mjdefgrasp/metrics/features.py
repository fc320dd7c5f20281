"""The seven pre-pickup grasp features (PROTOCOL.md "Features"), from contacts and hand state."""

from __future__ import annotations

import dataclasses

import numpy as np

FEATURE_COLUMNS = (
  "pure_dist",
  "perp_dist",
  "num_contacts",
  "edge_dist",
  "squeeze_dist",
  "gripper_sep",
  "grav_align",
)


@dataclasses.dataclass(frozen=True, kw_only=True)
class GraspFeatures:
  """Per-finger values are (left, right); the features are their means.

  pure_dist: patch centre to object centre of mass [m], per finger shape (2,).
  perp_dist: the same with the closing-axis component removed [m], shape (2,).
  num_contacts: contact points per finger, shape (2,).
  edge_dist: patch centre to the finger's distal edge, finger-width component removed [m], shape (2,).
  squeeze_dist: separation at first two-finger contact minus separation at F_p [m].
  gripper_sep: finger separation at F_p [m].
  Both separations are pad-to-surface (`mjdefgrasp.protocol.squeeze.surface_separation`): what a
  gripper with hard pads would read, without the soft contacts' penetration.
  grav_align: angle between the closing axis and world vertical [rad], in [0, π/2].
  """

  pure_dist: np.ndarray
  perp_dist: np.ndarray
  num_contacts: np.ndarray
  edge_dist: np.ndarray
  squeeze_dist: float
  gripper_sep: float
  grav_align: float

  def as_row(self) -> dict[str, float]:
    return {
      "pure_dist": float(np.mean(self.pure_dist)),
      "perp_dist": float(np.mean(self.perp_dist)),
      "num_contacts": float(np.mean(self.num_contacts)),
      "edge_dist": float(np.mean(self.edge_dist)),
      "squeeze_dist": float(self.squeeze_dist),
      "gripper_sep": float(self.gripper_sep),
      "grav_align": float(self.grav_align),
    }


def gravity_alignment(closing_axis: np.ndarray) -> np.ndarray:
  """Angle between the closing axis (a line: its sign is irrelevant) and vertical [rad], shape (...)."""
  axis = np.asarray(closing_axis, dtype=np.float64)
  axis = axis / np.linalg.norm(axis, axis=-1, keepdims=True)
  return np.arccos(np.clip(np.abs(axis[..., 2]), 0.0, 1.0))


def grasp_features(
  *,
  contact_points: list[np.ndarray],
  object_com: np.ndarray,
  hand_rotation: np.ndarray,
  distal_edge_centres: np.ndarray,
  contact_separation: float,
  separation: float,
) -> GraspFeatures:
  """Features at force convergence.

  Args:
    contact_points: world contact positions of each finger [m], (k_left, 3) and (k_right, 3).
    object_com: object centre of mass [m], shape (3,).
    hand_rotation: hand frame in world (columns: closing x, width y, approach z), shape (3, 3).
    distal_edge_centres: midpoint of each finger's distal pad edge [m], shape (2, 3).
    contact_separation: pad-to-surface finger separation when both fingers first touched [m].
    separation: pad-to-surface finger separation at F_p [m].
  """
  closing, width = hand_rotation[:, 0], hand_rotation[:, 1]
  centres = np.stack([np.mean(p, axis=0) if len(p) else np.full(3, np.nan) for p in contact_points])
  to_com = centres - np.asarray(object_com)[None]
  pure = np.linalg.norm(to_com, axis=1)
  perp = np.linalg.norm(to_com - np.outer(to_com @ closing, closing), axis=1)
  from_edge = centres - distal_edge_centres
  edge = np.linalg.norm(from_edge - np.outer(from_edge @ width, width), axis=1)
  return GraspFeatures(
    pure_dist=pure,
    perp_dist=perp,
    num_contacts=np.array([len(p) for p in contact_points], dtype=np.float64),
    edge_dist=edge,
    squeeze_dist=float(contact_separation - separation),
    gripper_sep=float(separation),
    grav_align=float(gravity_alignment(closing)),
  )
