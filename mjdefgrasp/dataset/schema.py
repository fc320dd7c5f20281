"""The results layout: table columns, grasp statuses, reference HDF5 dataset names.

An ``mjdefgrasp eval`` output directory holds:
  results.parquet   one row per (object, E, grasp): TABLE_COLUMNS
  arrays/<object>_E<E>.h5   per-grasp arrays under the DefGraspSim reference names (ARRAY_SHAPES)
  run.json          versions, full configuration, seed
"""

from __future__ import annotations

import enum


class GraspStatus(enum.Enum):
  """Outcome of one grasp evaluation (column ``status``)."""

  # squeeze converged and the pickup test ran to its end (success or not: see pickup_success); a
  # dynamic-test direction that diverged blanks its test's metric and is named in failure_reason
  OK = "ok"
  NO_CONTACT = "no_contact"  # a finger closed fully without touching the object
  INITIAL_COLLISION = "initial_collision"  # the hand intersects the object at the grasp pose
  SQUEEZE_TIMEOUT = "squeeze_timeout"  # force did not converge within the simulated time bound
  DROPPED = "dropped"  # the object slipped out during pickup
  SIM_FAILED = "sim_failed"  # NaN or runaway; `failure_reason` says which


METRIC_COLUMNS = (
  "pickup_success",
  "stress_max",  # [Pa]
  "deformation_max",  # [m]
  "strain_energy",  # [J]
  "linear_instability",  # [m/s²]
  "angular_instability",  # [rad/s²]
  "deformation_controllability",  # [m]
)

FEATURE_COLUMNS = (
  "pure_dist",  # [m]
  "perp_dist",  # [m]
  "num_contacts",
  "edge_dist",  # [m]
  "squeeze_dist",  # [m], pad-to-surface separations (metrics/features.py)
  "gripper_sep",  # [m], pad-to-surface
  "grav_align",  # [rad]
)

POSE_COLUMNS = ("px", "py", "pz", "qw", "qx", "qy", "qz")

TABLE_COLUMNS = (
  "object",
  "material",
  "young",  # [Pa]
  "poisson",
  "density",  # [kg/m³]
  "friction",
  "grasp_id",
  *POSE_COLUMNS,  # grasp pose in the object-mesh frame
  "status",
  # why the grasp failed; on an ok row, the dynamic-test directions that diverged ("linear
  # direction 3: runaway: ..."), whose test's metric is then NaN
  "failure_reason",
  *METRIC_COLUMNS,
  *FEATURE_COLUMNS,
  "target_force",  # F_p [N]
  "mass",  # [kg]
  "pickup_slip",  # object displacement on the pads (closing axis excluded) over the hold [m]
  "squeeze_time",  # simulated time to force convergence [s]
  "sim_time",  # simulated seconds of all this grasp's tests (directions included) [s]
  "wall_time",  # wall seconds of them (on Warp: its share of each batch) [s]
  "solver_warnings",  # squeeze and pickup steps whose constraint solve stopped at the iteration cap [-]
)

# Reference (DefGraspSim) HDF5 names and shapes: N grasps, n nodes, T elements, D = 16 directions.
ARRAY_SHAPES = {
  "pickup_success": ("N",),
  "pre_contact_se": ("N",),
  "se_at_force": ("N",),
  "se_under_gravity": ("N",),
  "gripper_distance_at_force": ("N",),
  "gripper_force_at_force": ("N",),
  "pre_contact_stresses": ("N", "T"),
  "stresses_at_force": ("N", "T"),
  "stresses_under_gravity": ("N", "T"),
  "pre_contact_positions": ("N", "n", 3),
  "positions_at_force": ("N", "n", 3),
  "positions_under_gravity": ("N", "n", 3),
  "pure_distances": ("N", 2),
  "perp_distances": ("N", 2),
  "edge_distances": ("N", 2),
  "num_gripper_contacts": ("N", 2),
  "gripper_positions_under_gravity": ("N", 2),
  "directions": ("N", "D", 3),
  "lin_acc_fail_accs": ("N", "D"),
  "ang_acc_fail_accs": ("N", "D"),
  "timed_out": ("N", "D"),  # DefGraspSim's name in its per-test files; ours, per test:
  "lin_acc_timed_out": ("N", "D"),
  "ang_acc_timed_out": ("N", "D"),
  "reorientation_meshes": ("N", "D", 4, "n", 3),
  "reorientation_stresses": ("N", "D", 4, "T"),
}
