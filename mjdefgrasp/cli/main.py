"""The ``mjdefgrasp`` command: ``build``, ``eval``, ``analyze``, ``report``, ``study``, ``import-defgraspsim``."""

from __future__ import annotations

import argparse
import sys

from mjdefgrasp.errors import InputError, notice


class _Parser(argparse.ArgumentParser):
  # argparse's own usage errors exit 2 already; keep its one-line form.
  def error(self, message):
    self.exit(2, f"{self.prog}: error: {message}\n")


def _add_material_args(parser: argparse.ArgumentParser, *, multiple_moduli: bool) -> None:
  from mjdefgrasp.material import ElasticModel

  if multiple_moduli:
    parser.add_argument("--young", default=None, help="Young's moduli [Pa], comma-separated (default 2e5)")
  else:
    parser.add_argument("--young", type=float, default=2e5, help="Young's modulus [Pa] (default 2e5)")
  parser.add_argument("--poisson", type=float, default=0.3, help="Poisson's ratio [-] (default 0.3)")
  parser.add_argument("--density", type=float, default=1000.0, help="density [kg/m^3] (default 1000)")
  parser.add_argument("--friction", type=float, default=0.7, help="friction coefficient [-] (default 0.7)")
  parser.add_argument("--damping", type=float, default=0.002, help="Rayleigh damping [s] (default 0.002)")
  parser.add_argument(
    "--material", default=ElasticModel.COROTATIONAL.value, help="elastic model: " + ", ".join(m.value for m in ElasticModel)
  )


def _add_object_args(parser: argparse.ArgumentParser, *, required: bool) -> None:
  parser.add_argument(
    "object",
    nargs=None if required else "?",
    default=None,
    help="primitive name (prism, spheroid, cup, ring, flask, cylinder, sphere_flat, cone, torus) or mesh file",
  )
  parser.add_argument("--scale", type=float, default=1.0, help="factor from file units to metres (0.001 for mm)")
  parser.add_argument("--element-size", type=float, default=None, help="target tetrahedron edge length [m]")


def make_parser() -> argparse.ArgumentParser:
  parser = _Parser(prog="mjdefgrasp", description=__doc__)
  sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

  build = sub.add_parser("build", help="tetrahedralize an object and write its MJCF scene")
  _add_object_args(build, required=True)
  _add_material_args(build, multiple_moduli=False)
  build.add_argument("-o", "--output", required=True, help="scene file to write (.xml)")
  build.add_argument("--no-cache", action="store_true", help="re-run the mesher even if a cached result exists")
  build.add_argument("--save-tet", default=None, help="also write the tetrahedral mesh (.msh, .mesh or .tet)")
  build.set_defaults(run=_run_build)

  from mjdefgrasp.cli import eval_command

  evaluate = sub.add_parser("eval", help="evaluate grasps on an object (pickup and dynamic tests)")
  _add_object_args(evaluate, required=False)
  _add_material_args(evaluate, multiple_moduli=True)
  eval_command.add_arguments(evaluate)
  evaluate.set_defaults(run=eval_command.run)

  from mjdefgrasp.cli import analysis_commands

  analyze = sub.add_parser("analyze", help="feature importance, plots and renders of eval results")
  analysis_commands.add_analyze_arguments(analyze)
  analyze.set_defaults(run=analysis_commands.run_analyze)
  report = sub.add_parser("report", help="self-contained HTML report of eval results")
  analysis_commands.add_report_arguments(report)
  report.set_defaults(run=analysis_commands.run_report)

  from mjdefgrasp.cli import study_commands

  study = sub.add_parser("study", help="multi-object, multi-modulus study (resumable; local or Ray)")
  study_commands.add_study_arguments(study)
  study.set_defaults(run=study_commands.run_study)
  importer = sub.add_parser("import-defgraspsim", help="convert DefGraspSim result files into our table")
  study_commands.add_import_arguments(importer)
  importer.set_defaults(run=study_commands.run_import)
  return parser


def _material_from_args(args, young: float):
  from mjdefgrasp.material import Material

  return Material(
    model=args.material,
    young=young,
    poisson=args.poisson,
    density=args.density,
    friction=args.friction,
    damping=args.damping,
  )


def _run_build(args) -> int:
  import pathlib

  from mjdefgrasp.mesh import io
  from mjdefgrasp.mesh.source import load_object
  from mjdefgrasp.scene.build import build_scene
  from mjdefgrasp.scene.load import load_model
  from mjdefgrasp.tetra.mesher import TetraConfig

  material = _material_from_args(args, args.young)
  output = pathlib.Path(args.output)
  if output.suffix.lower() != ".xml":
    raise InputError(f"{output}: the scene file must end in .xml")
  if args.save_tet and pathlib.Path(args.save_tet).suffix.lower() not in io.TET_WRITE_SUFFIXES:
    # checked before the scene is written, so a bad name leaves no half of the output
    raise InputError(f"{args.save_tet}: cannot write tetrahedral mesh format {pathlib.Path(args.save_tet).suffix!r}; "
                     f"use {', '.join(io.TET_WRITE_SUFFIXES)}")
  obj = load_object(
    args.object, scale=args.scale, tetra=TetraConfig(element_size=args.element_size), use_cache=not args.no_cache
  )
  for text in obj.notices:
    notice(text)
  scene = build_scene(obj, material, asset_prefix=output.stem)
  load_model(scene)  # compile once so a scene that MuJoCo rejects is never written
  scene.write(output)
  if args.save_tet:
    io.save_tetmesh(obj.tet, args.save_tet)
  print(f"{obj.name}: {obj.quality.summary()}")
  print(f"mass {scene.mass:.4g} kg, meshing {obj.mesh_seconds:.2f} s{' (cached)' if obj.cached else ''}")
  print(f"wrote {output}")
  return 0


def main(argv: list[str] | None = None) -> int:
  parser = make_parser()
  args = parser.parse_args(argv)
  try:
    return args.run(args)
  except InputError as exc:
    print(f"mjdefgrasp: error: {exc}", file=sys.stderr)
    return InputError.exit_code
  except OSError as exc:
    # the file system refused a path the user gave (a file where a folder must be, no permission)
    where = f"{exc.filename}: " if exc.filename else ""
    print(f"mjdefgrasp: error: {where}{exc.strerror or exc}", file=sys.stderr)
    return InputError.exit_code
  except KeyboardInterrupt:
    print("mjdefgrasp: interrupted", file=sys.stderr)
    return 130


if __name__ == "__main__":
  sys.exit(main())
