"""Loading scenes written by ``build_scene`` back into MuJoCo, material settings included."""

from __future__ import annotations

import dataclasses
import pathlib

import mujoco
import numpy as np

from mjdefgrasp import elasticity
from mjdefgrasp.errors import InputError
from mjdefgrasp.material import ElasticModel, Material
from mjdefgrasp.scene.build import FLEX_NAME, Scene


@dataclasses.dataclass(frozen=True, kw_only=True)
class SceneInfo:
  """What a scene file records about its object (from its <custom> section).

  object_name: name; material: the object's material; offset: mesh frame → world [m], shape (3,).
  """

  object_name: str
  material: Material
  offset: np.ndarray


def load_spec(source: str | pathlib.Path | Scene) -> mujoco.MjSpec:
  """An MjSpec of the scene with MjSpec-only material settings (Neo-Hookean) applied."""
  if isinstance(source, Scene):
    spec = mujoco.MjSpec.from_string(source.xml, assets=source.assets)
  else:
    path = pathlib.Path(source)
    if not path.is_file():
      raise InputError(f"{path}: no such scene file")
    try:
      spec = mujoco.MjSpec.from_file(str(path))
    except ValueError as exc:
      raise InputError(f"{path}: not a loadable MJCF scene ({str(exc).splitlines()[0]})") from exc
  info = scene_info(spec)
  if info.material.model is not ElasticModel.RIGID:
    elasticity.apply_to_spec(spec, info.material, flex_name=FLEX_NAME)
  return spec


def load_model(source: str | pathlib.Path | Scene) -> mujoco.MjModel:
  return load_spec(source).compile()


def scene_info(spec: mujoco.MjSpec) -> SceneInfo:
  texts = {t.name: t.data for t in spec.texts}
  numerics = {n.name: np.asarray(n.data, dtype=np.float64) for n in spec.numerics}
  try:
    young, poisson, density, friction, damping = numerics["mjdefgrasp_material_params"]
    material = Material(
      model=texts["mjdefgrasp_material"],
      young=young,
      poisson=poisson,
      density=density,
      friction=friction,
      damping=damping,
    )
    return SceneInfo(object_name=texts["mjdefgrasp_object"], material=material, offset=numerics["mjdefgrasp_object_offset"])
  except KeyError as missing:
    raise InputError(f"scene was not written by mjdefgrasp build (no {missing} entry in <custom>)") from None
