"""Parity of the Warp backend with MuJoCo C on the same grasps, through `mjdefgrasp.evaluate`.

Runs one (object, E) with the same grasp set on both backends and prints the issue's criteria:
the share of grasps with the same `pickup_success` (goal ≥ 95 %) and the median relative
difference of the continuous metrics and features over the grasps both backends evaluated (goal
≤ 10 %), per column and over all columns.

Usage (GPU machine; --device cpu for a functional check on any machine):
  PYTHONPATH=. python tools/parity_warp.py [--object prism] [--young 2e5 [2e6 ...]] [--grasps 50]
      [--tests pickup] [--device cuda] [--jobs N] [--json out.json]
      [--iterations N] [--hold-time S]     (a low cap and short hold: a quick CPU check)
      [--timestep S]                        (both runs at this simulation step [s])
      [--warp-tolerance scene 1e-4]         (one Warp run per solver tolerance, each against C)
      [--warp-iterations scene 100]         (and per solver iteration cap)
      [--warp-timestep scene 0.002]         (and per simulation step [s] of the Warp scene; C keeps the scene's)
      [--c-tolerance 1e-4]                  (also C at this tolerance, against C at the scene's)
      [--c-dir DIR [--c-only | --c-table | --warp-only]]  (C run first, elsewhere, or beside: see below)
      [--warp-separate-moduli]              (several --young: one Warp battery per modulus, not one shared batch)
  python tools/parity_warp.py --compare C_TABLE WARP_TABLE   (two saved results.parquet, same grasps:
                                        the criteria again, simulating nothing)

The MuJoCo C side can run on another machine first: `--c-dir DIR --c-only` samples the grasps into
DIR/grasps.npy and evaluates them there; a later run with the same `--c-dir` (the folder carried
along) evaluates the same grasp file, and where `evaluate` finds the run's configuration hash
unchanged it resumes every finished C grasp instead of re-simulating, so only the Warp side runs
(the C wall time is then not quoted). Where the folder's per-grasp files are too large to carry,
`--c-table` takes C's table (c/results.parquet, with grasps.npy) as it is, after checking it holds
the same grasps at the same E. `--warp-only` runs only the Warp side on DIR/grasps.npy, into
DIR/w_<setting>/, while C runs beside it (another process on the same machine); `--compare` then
takes the two tables.

With several moduli, each run is one `evaluate` call of all of them: on Warp their grasps share
each batch, every modulus's worlds scaled to it (backends.warp_moduli), unless
`--warp-separate-moduli`. The criteria are printed over all of the moduli's grasps and per modulus.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import pathlib
import sys
import tempfile
import time

import numpy as np

REPO = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from mjdefgrasp.api import SCENE, evaluate, grasp_candidates  # noqa: E402
from mjdefgrasp.grasps.io import save_grasps  # noqa: E402
from mjdefgrasp.material import Material  # noqa: E402
from mjdefgrasp.mesh.source import load_object  # noqa: E402
from mjdefgrasp.tetra.mesher import TetraConfig  # noqa: E402
from mjdefgrasp.dataset import schema  # noqa: E402
from mjdefgrasp.protocol.config import PickupConfig, ProtocolConfig  # noqa: E402
from mjdefgrasp.scene.build import SceneConfig  # noqa: E402
from bench_warp import timestep_arg  # noqa: E402  (bench_warp's --timestep values)

GOAL_SAME_SUCCESS = 0.95
GOAL_MEDIAN_RELATIVE = 0.10
# Relative differences of values this close to zero are meaningless (a contact-free edge distance,
# say); the floor is per column: this fraction of the column's median magnitude.
FLOOR_FRACTION = 1e-3


def relative_differences(c: np.ndarray, w: np.ndarray) -> np.ndarray:
  """|c − w| / max(|c|, |w|, floor) where both are finite, floor from the column's magnitude."""
  both = np.isfinite(c) & np.isfinite(w)
  if not np.any(both):
    return np.zeros(0)
  floor = max(FLOOR_FRACTION * float(np.median(np.abs(c[both]))), 1e-12)
  return np.abs(c[both] - w[both]) / np.maximum(np.maximum(np.abs(c[both]), np.abs(w[both])), floor)


def read_c_table(table: pathlib.Path, grasp_file: pathlib.Path, *, young: tuple[float, ...]):
  """MuJoCo C's results table from an earlier run, checked to hold this comparison's grasps at
  this E (the device call that runs the Warp side cannot carry the run's per-grasp files)."""
  import pandas as pd

  from mjdefgrasp.grasps.io import load_grasps

  if not table.is_file():
    sys.exit(f"parity_warp: {table} does not exist (run --c-only first)")
  c = in_order(pd.read_parquet(table))
  poses = load_grasps(grasp_file).poses
  if sorted(set(c.young.tolist())) != sorted(young) or len(c) != len(poses) * len(young):
    sys.exit(f"parity_warp: {table} was run at E = {sorted(set(c.young.tolist()))} Pa, not {sorted(young)}")
  for _, rows in c.groupby("young"):
    if not np.allclose(rows[["px", "py", "pz", "qw", "qx", "qy", "qz"]].to_numpy(), poses, atol=1e-12):
      sys.exit(f"parity_warp: {table} holds other grasps than {grasp_file}")
  return c


def in_order(table):
  """A results table sorted by (young, grasp_id): two tables of the same grasps and moduli align."""
  return table.sort_values(["young", "grasp_id"]).reset_index(drop=True)


def compare_moduli(c, w) -> dict:
  """compare() over all rows, and with several moduli also per modulus (under "per_modulus")."""
  c, w = in_order(c), in_order(w)
  if len(c) != len(w) or not (np.array_equal(c.grasp_id.to_numpy(), w.grasp_id.to_numpy())
                              and np.allclose(c.young.to_numpy(), w.young.to_numpy())):
    sys.exit("parity_warp: the two tables do not hold the same grasps at the same moduli")
  row = compare(c, w)
  moduli = sorted(set(c.young.tolist()))
  if len(moduli) > 1:
    row["per_modulus"] = {e: compare(c[c.young == e].reset_index(drop=True), w[w.young == e].reset_index(drop=True)) for e in moduli}
  return row


def _tolerance(text: str) -> float | None:
  return None if text == "scene" else float(text)


def _solver(text: str) -> str | None:
  """A --warp-solver value: 'scene' (None: the scene's, CG) or a solver name."""
  return None if text == "scene" else text


def _iterations(text: str) -> int | None:
  """A --warp-iterations value: 'scene' (None: the scene's cap) or a count."""
  return None if text == "scene" else int(text)


def main() -> None:
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--object", default="prism")
  parser.add_argument("--young", type=float, nargs="+", default=[2e5], help="Young's modulus or moduli [Pa] (default 2e5)")
  parser.add_argument("--grasps", type=int, default=50)
  parser.add_argument("--tests", default="pickup", help="tests of both runs (default pickup)")
  parser.add_argument("--device", default="cuda", choices=["cuda", "cpu"])
  parser.add_argument("--jobs", type=int, default=os.cpu_count(), help="MuJoCo C worker processes")
  parser.add_argument("--seed", type=int, default=0)
  parser.add_argument("--json", type=pathlib.Path)
  parser.add_argument("--iterations", type=int, default=None,
                      help="solver iteration cap of both runs (default: the scene's; a low cap for CPU checks)")
  parser.add_argument("--hold-time", type=float, default=None, help="pickup hold [s] (default: the paper's)")
  parser.add_argument("--timestep", type=timestep_arg, default=None,
                      help="simulation step [s] of both runs, the contacts kept as stiff (SceneConfig.with_timestep; default: the scene's)")
  parser.add_argument("--c-dir", type=pathlib.Path, default=None,
                      help="the MuJoCo C run's folder (grasps.npy, c/): reused where finished, so C can run elsewhere first")
  parser.add_argument("--warp-tolerance", type=_tolerance, nargs="+", default=[None],
                      help="Warp solver tolerance(s), one Warp run each; 'scene' = the scene's (default)")
  parser.add_argument("--warp-iterations", type=_iterations, nargs="+", default=[None],
                      help="Warp solver iteration cap(s), one Warp run per (tolerance, cap); 'scene' = the scene's (default)")
  parser.add_argument("--warp-solver", type=_solver, nargs="+", default=[None],
                      help="Warp constraint solver(s) (cg, newton), one Warp run per (tolerance, cap, solver); 'scene' = the scene's (default)")
  parser.add_argument("--warp-timestep", type=timestep_arg, nargs="+", default=[None],
                      help="simulation step(s) [s] of the Warp scene, one Warp run per (tolerance, cap, solver, step),"
                           " the contacts kept as stiff (SceneConfig.with_timestep); C keeps the scene's."
                           " 'scene' = the scene's (default)")
  parser.add_argument("--c-tolerance", type=float, default=None,
                      help="also run MuJoCo C at this solver tolerance and compare it with C at the scene's")
  parser.add_argument("--warp-separate-moduli", action="store_true",
                      help="with several --young, one Warp battery per modulus instead of one shared batch")
  parser.add_argument("--c-only", action="store_true", help="run the MuJoCo C side only (into --c-dir)")
  parser.add_argument("--warp-only", action="store_true",
                      help="run the Warp side only, on --c-dir's grasps.npy, into --c-dir (C may be running beside it)")
  parser.add_argument("--c-table", action="store_true",
                      help="take C's results from --c-dir's c/results.parquet as they are (its per-grasp files need not come along)")
  parser.add_argument("--compare", type=pathlib.Path, nargs=2, metavar=("C_TABLE", "WARP_TABLE"),
                      help="compare two saved results tables (same grasps, same order) and simulate nothing")
  args = parser.parse_args()
  if args.compare:
    import pandas as pd

    c, w = (pd.read_parquet(table) for table in args.compare)
    print_row(compare_moduli(c, w))
    return
  if (args.c_only or args.c_table or args.warp_only) and args.c_dir is None:
    parser.error("--c-only, --c-table and --warp-only need --c-dir")
  if sum((args.c_only, args.c_table, args.warp_only)) > 1:
    parser.error("--c-only, --c-table and --warp-only exclude one another")

  folder = args.c_dir or pathlib.Path(tempfile.mkdtemp(prefix="parity-"))
  grasps = args.grasps
  if args.c_dir is not None:
    grasp_file = folder / "grasps.npy"
    if not grasp_file.exists():
      folder.mkdir(parents=True, exist_ok=True)
      obj = load_object(args.object, tetra=TetraConfig())
      save_grasps(grasp_candidates(obj, grasps=args.grasps, friction=Material().friction, seed=args.seed), grasp_file)
    grasps = grasp_file
  young = tuple(args.young)
  common = dict(young=young if len(young) > 1 else young[0], grasps=grasps, tests=args.tests, seed=args.seed, progress=True)
  scene = SceneConfig() if args.iterations is None else SceneConfig(iterations=args.iterations)
  common["scene_config"] = scene.with_timestep(args.timestep)  # the default SceneConfig() hashes as evaluate's own
  if args.hold_time is not None:
    common["protocol"] = ProtocolConfig(pickup=PickupConfig(hold_time=args.hold_time))
  c_reused = args.c_table or (args.c_dir is not None and (folder / "c" / "results.parquet").exists())
  started = time.perf_counter()
  if args.warp_only:
    c = None
  elif args.c_table:
    c = read_c_table(folder / "c" / "results.parquet", grasps, young=young)
  else:
    c = evaluate(args.object, out=folder / "c", backend="mujoco", jobs=args.jobs, **common)
  c_wall = time.perf_counter() - started
  if args.c_tolerance is not None and c is not None:
    scene = dataclasses.replace(common["scene_config"], tolerance=args.c_tolerance)
    looser = evaluate(args.object, out=folder / f"c_tol{args.c_tolerance:g}", backend="mujoco", jobs=args.jobs,
                      **{**common, "scene_config": scene})
    row = compare_moduli(c, looser)
    print(f"\nMuJoCo C at solver tolerance {args.c_tolerance:g} against C at the scene's:"
          f" same pickup_success {100 * row['same_pickup_success']:.0f} %,"
          f" median relative difference {100 * row['median_relative']:.2f} %")
    print_columns(row)
  if args.c_only:
    print(f"MuJoCo C: {len(c)} grasps in {c_wall:.0f} s into {folder / 'c'}")
    return
  c_where = "not run here (--warp-only)" if c is None else f"resumed from {folder / 'c'} (simulated earlier, elsewhere)" if c_reused else f"{c_wall:.1f} s on {args.jobs} processes"
  shared = len(young) > 1 and not args.warp_separate_moduli
  moduli_text = ", ".join(f"{e:g}" for e in young) + (" (Warp: one shared batch)" if shared else "")
  print(f"\n{args.object} E={moduli_text} Pa, {args.grasps} grasps, tests {args.tests}, Warp on {args.device}; MuJoCo C {c_where}")
  runs = []
  settings = [(t, n, m, h) for t in args.warp_tolerance for n in args.warp_iterations for m in args.warp_solver
              for h in args.warp_timestep]
  for tolerance, cap, solver, timestep in settings:
    started = time.perf_counter()
    tol_text = "scene" if tolerance is None else f"{tolerance:g}"
    label = (tol_text + ("" if cap is None else f"_it{cap}") + ("" if solver is None else f"_{solver}")
             + ("" if timestep is None else f"_dt{timestep:g}"))
    warp_common = {**common, "scene_config": common["scene_config"].with_timestep(timestep)}
    label += "_separate" if len(young) > 1 and args.warp_separate_moduli else ""
    # the tool's None is the scene's setting (its runs and recorded commands predate evaluate's soft default)
    w = evaluate(args.object, out=folder / f"w_{label}", backend="warp", device=args.device,
                 warp_tolerance=SCENE if tolerance is None else tolerance, warp_iterations=SCENE if cap is None else cap,
                 warp_solver=solver, warp_shared_moduli=not args.warp_separate_moduli, **warp_common)
    row = compare_moduli(c, w) if c is not None else dict(statuses_warp=w.status.value_counts().to_dict(), table=str(folder / f"w_{label}"))
    row.update(warp_tolerance=tolerance, warp_iterations=cap, warp_solver=solver, warp_timestep=timestep,
               warp_wall_s=time.perf_counter() - started)
    runs.append(row)
    cap_text = "the scene's iteration cap" if cap is None else f"iteration cap {cap}"
    solver_text = "the scene's solver (CG)" if solver is None else f"solver {solver}"
    step_text = f"timestep {1e3 * warp_common['scene_config'].timestep:g} ms"
    print(f"\n  Warp solver tolerance {tol_text}, {cap_text}, {solver_text}, {step_text}:"
          f" {row['warp_wall_s']:.1f} s wall")
    if c is None:
      print(f"  Warp statuses {row['statuses_warp']}; table in {row['table']} (compare with --compare)")
    else:
      print_row(row)
    if args.json:  # after each run, so a run cut short keeps the ones before
      args.json.write_text(json.dumps(dict(
        object=args.object, young=list(young), shared_batch=shared, grasps=args.grasps, tests=args.tests, device=args.device,
        c_wall_s=None if c_reused or c is None else c_wall, c_reused=c_reused, runs=runs,
      ), indent=2, default=float))
      print(f"wrote {args.json}")


def print_row(row: dict) -> None:
  """compare()'s criteria, the grasps whose status differs, then the per-column lines."""
  print(f"  same status {100 * row['same_status']:.0f} %, same pickup_success {100 * row['same_pickup_success']:.0f} %"
        f" (goal >= {100 * GOAL_SAME_SUCCESS:.0f} %); statuses C {row['statuses_c']}, Warp {row['statuses_warp']}")
  for grasp in row["status_differs"]:
    print(f"    grasp {grasp['grasp_id']}: C {grasp['status_c']} (pickup_slip {grasp['pickup_slip_c']:.3g} m),"
          f" Warp {grasp['status_warp']} (pickup_slip {grasp['pickup_slip_warp']:.3g} m) {grasp['failure_reason_warp'] or ''}")
  print_columns(row)
  print(f"  all columns: median relative difference {100 * row['median_relative']:.2f} % (goal <= {100 * GOAL_MEDIAN_RELATIVE:.0f} %)")
  for young, part in row.get("per_modulus", {}).items():
    print(f"  E = {young:g} Pa: same pickup_success {100 * part['same_pickup_success']:.0f} %,"
          f" median relative difference {100 * part['median_relative']:.2f} %; statuses C {part['statuses_c']},"
          f" Warp {part['statuses_warp']}")


def print_columns(row: dict) -> None:
  """compare()'s per-column lines: relative, and in the column's own unit."""
  for name, col in row["per_column"].items():
    print(f"    {name:28s} median relative difference {100 * col['median']:6.2f} % over {col['grasps']} grasps"
          f" (median |difference| {col['median_absolute']:.3g} of median |value| {col['median_value']:.3g})")


def compare(c, w) -> dict:
  """The issue's parity criteria of one Warp table against the C table (same grasps, same order)."""
  same_status = float(np.mean(c.status.to_numpy() == w.status.to_numpy()))
  cs, ws = c.pickup_success.to_numpy(dtype=float), w.pickup_success.to_numpy(dtype=float)
  same_success = float(np.mean((cs == ws) | (np.isnan(cs) & np.isnan(ws))))
  columns = [name for name in schema.METRIC_COLUMNS + schema.FEATURE_COLUMNS if name != "pickup_success"]
  per_column, pooled = {}, []
  for name in columns:
    cv, wv = c[name].to_numpy(dtype=float), w[name].to_numpy(dtype=float)
    diffs = relative_differences(cv, wv)
    if len(diffs):
      both = np.isfinite(cv) & np.isfinite(wv)
      # in the column's own unit too: squeeze_dist, the difference of two finger separations, has a
      # large relative difference where the separations themselves agree to a few micrometres
      per_column[name] = dict(median=float(np.median(diffs)), grasps=int(len(diffs)),
                              median_absolute=float(np.median(np.abs(cv[both] - wv[both]))),
                              median_value=float(np.median(np.abs(cv[both]))))
      pooled.append(diffs)
  overall = float(np.median(np.concatenate(pooled))) if pooled else float("nan")
  differs = c.status.to_numpy() != w.status.to_numpy()
  status_differs = [
    dict(grasp_id=int(c.grasp_id.iloc[i]), status_c=c.status.iloc[i], status_warp=w.status.iloc[i],
         pickup_slip_c=float(c.pickup_slip.iloc[i]), pickup_slip_warp=float(w.pickup_slip.iloc[i]),
         failure_reason_c=c.failure_reason.iloc[i], failure_reason_warp=w.failure_reason.iloc[i])
    for i in np.flatnonzero(differs)
  ]
  return dict(same_status=same_status, same_pickup_success=same_success, per_column=per_column, median_relative=overall,
              statuses_c=c.status.value_counts().to_dict(), statuses_warp=w.status.value_counts().to_dict(),
              status_differs=status_differs)


if __name__ == "__main__":
  main()
