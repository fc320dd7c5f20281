"""Dimensions and masses of the Franka-style parallel-jaw hand (models/franka_hand/README.md cites each).

Hand frame (the grasp-pose frame of DefGraspSim): origin at the palm's back face, +z approach,
+x closing axis, +y finger width. Finger joint q ∈ [0, max_travel] is the distance of a pad's
contact face from the centre plane x = 0, so the jaw opening is 2q.
"""

from __future__ import annotations

import dataclasses


@dataclasses.dataclass(frozen=True, kw_only=True)
class HandGeometry:
  """Attributes (all SI):

  palm_half_size: palm collision box half extents along x, y, z [m], shape (3,).
  finger_base_z: z of the finger bodies' base, where the palm ends [m].
  distal_edge_z: z of the fingertip distal edge [m] (0.112 m from the palm, PROTOCOL.md).
  max_travel: travel of each finger from the centre line [m] (0 to 0.04).
  pad_thickness: pad extent along x [m].
  pad_width: pad extent along y [m].
  pad_length: pad extent along z, ending at the distal edge [m].
  pad_fillet: fillet radius of the pad's edges [m].
  finger_thickness: finger body extent along x behind the pad [m].
  finger_width: finger body extent along y [m].
  palm_mass: mass of the palm [kg].
  finger_mass: mass of each finger [kg].
  """

  palm_half_size: tuple[float, float, float] = (0.1025, 0.0325, 0.0292)
  finger_base_z: float = 0.0584
  distal_edge_z: float = 0.112
  max_travel: float = 0.04
  pad_thickness: float = 0.004
  pad_width: float = 0.018
  pad_length: float = 0.022
  pad_fillet: float = 0.0015
  finger_thickness: float = 0.008
  finger_width: float = 0.020
  palm_mass: float = 0.90
  finger_mass: float = 0.05

  @property
  def finger_length(self) -> float:
    return self.distal_edge_z - self.finger_base_z

  @property
  def pad_centre_z(self) -> float:
    return self.distal_edge_z - 0.5 * self.pad_length

  @property
  def total_mass(self) -> float:
    return self.palm_mass + 2.0 * self.finger_mass


FRANKA = HandGeometry()
