"""Elastic models of the object's tetrahedra: co-rotational (plugin), StVK and Neo-Hookean.

Importing this package registers the compiled plugin `mjdefgrasp.corotational` with MuJoCo when
the library has been built (idempotent), so saved scene files load with
`mujoco.MjModel.from_xml_path`. A checkout without the library keeps working for the other
models; requesting the co-rotational one there raises PluginMissingError.
"""

from __future__ import annotations

from mjdefgrasp.elasticity import _plugin
from mjdefgrasp.elasticity._plugin import PLUGIN_NAME, PluginMissingError, PluginStats, ensure_registered, is_available
from mjdefgrasp.elasticity._plugin import stats as plugin_stats
from mjdefgrasp.elasticity.constitutive import (
    ReferenceShape,
    StressState,
    element_stress,
    nodal_forces,
    reference_shape,
    strain_energy,
)
from mjdefgrasp.elasticity.mjcf import apply_to_spec, extension_xml, find_flex, flexcomp_children_xml, instance_name

__all__ = [
    "PLUGIN_NAME",
    "PluginMissingError",
    "PluginStats",
    "ReferenceShape",
    "StressState",
    "apply_to_spec",
    "element_stress",
    "ensure_registered",
    "extension_xml",
    "find_flex",
    "flexcomp_children_xml",
    "instance_name",
    "is_available",
    "nodal_forces",
    "plugin_stats",
    "reference_shape",
    "strain_energy",
]

_plugin.register_if_built()
