"""MJCF and MjSpec pieces that select an object's elastic model (for the scene builder)."""

from __future__ import annotations

import mujoco

from mjdefgrasp.elasticity import _plugin
from mjdefgrasp.errors import InputError
from mjdefgrasp.material import ElasticModel, Material

# MjSpec's experimental material switch for 3D flexes (mjsFlex.elastic3d).
ELASTIC3D_STVK = 0
ELASTIC3D_NEOHOOKEAN = 1


def instance_name(flex_name: str) -> str:
  """Name of the plugin instance bound to a flex."""
  return f"{flex_name}_corotational"


def flexcomp_children_xml(material: Material, *, flex_name: str) -> str:
  """MJCF to place inside the object's <flexcomp>: nothing for any model.

  The plugin instance is declared in <extension> and names its flex, rather than being attached
  through <flexcomp><plugin>: that would mark every vertex body as a plugin body, which MuJoCo Warp
  refuses to load.
  """
  del material, flex_name
  return ""


def extension_xml(material: Material, *, flex_name: str) -> str:
  """MJCF for the top-level <extension> section ("" unless the model is co-rotational).

  young/poisson must equal the flex's <elasticity> values: the plugin replaces exactly the native
  StVK force computed from them by the co-rotational one.
  """
  if material.model is not ElasticModel.COROTATIONAL:
    return ""
  _plugin.ensure_registered()
  return (
      f'<plugin plugin="{_plugin.PLUGIN_NAME}">'
      f'<instance name="{instance_name(flex_name)}">'
      f'<config key="flex" value="{flex_name}"/>'
      f'<config key="young" value="{material.young!r}"/>'
      f'<config key="poisson" value="{material.poisson!r}"/>'
      "</instance></plugin>"
  )


def find_flex(spec: mujoco.MjSpec, flex_name: str):
  for flex in spec.flexes:
    if flex.name == flex_name:
      return flex
  raise InputError(f"the scene has no flex named {flex_name!r}")


def apply_to_spec(spec: mujoco.MjSpec, material: Material, *, flex_name: str) -> None:
  """MjSpec-only settings of a material: Neo-Hookean's elastic3d switch; no-op otherwise."""
  if material.model is ElasticModel.NEOHOOKEAN:
    find_flex(spec, flex_name).elastic3d = ELASTIC3D_NEOHOOKEAN
  elif material.model in (ElasticModel.COROTATIONAL, ElasticModel.STVK):
    find_flex(spec, flex_name).elastic3d = ELASTIC3D_STVK
