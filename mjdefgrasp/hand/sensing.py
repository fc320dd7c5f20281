"""Per-finger contact with the object: closing-axis normal force, contact points, counts.

`contacts_per_finger` is a function of contact arrays only (what a Warp kernel would read from
its contact buffer); `finger_contacts` extracts those arrays from one MuJoCo MjData.
"""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np

from mjdefgrasp.errors import InputError
from mjdefgrasp.hand.attach import HandHandles, HandIds

_NO_FLEX = -1


@dataclasses.dataclass(frozen=True, kw_only=True)
class FingerContacts:
  """Contacts between each finger (left, right) and the object, world frame.

  normal_force: Σ of the contact forces the finger applies to the object, projected on the
    finger's closing direction [N] (positive when squeezing), shape (2,).
  points: contact positions [m], one (k_i, 3) array per finger.
  count: number of contacts per finger, shape (2,).
  in_contact: count > 0, shape (2,).
  depth: how deep the finger's deepest contact sinks into the object [m] (MuJoCo's soft contacts
    let a pad penetrate; 0 without contact), shape (2,).
  """

  normal_force: np.ndarray
  points: list[np.ndarray]
  count: np.ndarray
  in_contact: np.ndarray
  depth: np.ndarray


def _member(ids: np.ndarray, of: np.ndarray) -> np.ndarray:
  """np.isin(ids, of) for the few ids of a finger or rigid object; np.isin's sort costs more than
  this comparison at every step of every grasp."""
  return (ids[..., None] == np.asarray(of).reshape(-1)).any(axis=-1)


def contacts_per_finger(
  *,
  contact_geom: np.ndarray,
  contact_flex: np.ndarray,
  contact_pos: np.ndarray,
  contact_frame: np.ndarray,
  contact_force: np.ndarray,
  contact_dist: np.ndarray,
  finger_geoms: np.ndarray,
  closing_direction: np.ndarray,
  object_flex: int | None = None,
  object_geoms: np.ndarray | None = None,
) -> FingerContacts:
  """Sorts contacts by finger.

  contact_geom, contact_flex: (ncon, 2) ids of each side (−1 where the side is not a geom / flex).
  contact_pos (ncon, 3) [m]; contact_frame (ncon, 9): rows normal, tangent, tangent (MuJoCo's
  contact.frame, normal from side 0 to side 1); contact_force (ncon, 6): mj_contactForce, the
  force side 0 exerts on side 1 in the contact frame [N]; contact_dist (ncon,): signed distance
  [m], negative when penetrating.
  finger_geoms (2, k): collision geoms of each finger; closing_direction (2, 3): unit world vector
  along which each pad moves when closing.
  object_flex / object_geoms: the object, a flex id or rigid geom ids (exactly one).
  """
  if (object_flex is None) == (object_geoms is None):
    raise InputError("name the object by exactly one of a flex id or rigid geom ids")
  geom = np.asarray(contact_geom).reshape(-1, 2)
  if object_flex is not None:
    on_object = np.asarray(contact_flex).reshape(-1, 2) == object_flex
  else:
    on_object = _member(geom, object_geoms)
  frame = np.asarray(contact_frame, dtype=float).reshape(-1, 3, 3)
  world_force = np.einsum("cji,cj->ci", frame, np.asarray(contact_force, dtype=float)[:, :3])
  dist = np.asarray(contact_dist, dtype=float).reshape(-1)
  forces, points, counts, depth = np.zeros(2), [], np.zeros(2, dtype=int), np.zeros(2)
  for f in range(2):
    finger_side = _member(geom, finger_geoms[f])
    # A contact counts when one side is this finger and the other the object; the force on the
    # object is +force if the finger is side 0, −force if it is side 1.
    as_first = finger_side[:, 0] & on_object[:, 1]
    as_second = finger_side[:, 1] & on_object[:, 0]
    sign = as_first.astype(float) - as_second.astype(float)
    mask = as_first | as_second
    forces[f] = np.sum(sign[mask] * (world_force[mask] @ closing_direction[f]))
    points.append(np.asarray(contact_pos, dtype=float).reshape(-1, 3)[mask].copy())
    counts[f] = int(mask.sum())
    depth[f] = max(0.0, -float(dist[mask].min())) if counts[f] else 0.0
  return FingerContacts(normal_force=forces, points=points, count=counts, in_contact=counts > 0, depth=depth)


def closing_directions(data: mujoco.MjData, ids: HandIds) -> np.ndarray:
  """World unit vectors along which the left and right pads close, shape (2, 3)."""
  x_axis = data.xmat[ids.hand_body].reshape(3, 3)[:, 0]
  return np.stack([-x_axis, x_axis])


def finger_contacts(
  model: mujoco.MjModel,
  data: mujoco.MjData,
  hand: HandHandles | HandIds,
  *,
  flex_id: int | None = None,
  object_geoms: np.ndarray | None = None,
) -> FingerContacts:
  """FingerContacts of one MjData after mj_forward / mj_step (contacts and efc forces current)."""
  ids = hand if isinstance(hand, HandIds) else hand.ids(model)
  ncon = data.ncon
  contact = data.contact
  force = np.zeros((ncon, 6))
  for i in range(ncon):
    mujoco.mj_contactForce(model, data, i, force[i])
  return contacts_per_finger(
    contact_geom=contact.geom[:ncon],
    contact_flex=contact.flex[:ncon] if ncon else np.full((0, 2), _NO_FLEX),
    contact_pos=contact.pos[:ncon],
    contact_frame=contact.frame[:ncon],
    contact_force=force,
    contact_dist=contact.dist[:ncon],
    finger_geoms=ids.finger_geoms,
    closing_direction=closing_directions(data, ids),
    object_flex=flex_id,
    object_geoms=object_geoms,
  )
