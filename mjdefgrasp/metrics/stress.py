"""Stress and strain-energy metrics of the object's material model, from node positions."""

from __future__ import annotations

import dataclasses

import numpy as np

from mjdefgrasp import elasticity
from mjdefgrasp.material import ElasticModel, Material
from mjdefgrasp.tetra.tetmesh import TetMesh


@dataclasses.dataclass(frozen=True, kw_only=True)
class StressSummary:
  """von_mises: per-element von Mises stress [Pa], shape (..., T); stress_max: its maximum [Pa],
  shape (...); strain_energy: ∫ψ dV [J], shape (...)."""

  von_mises: np.ndarray
  stress_max: np.ndarray
  strain_energy: np.ndarray


def stress_summary(material: Material, reference: TetMesh, positions: np.ndarray) -> StressSummary:
  """Stress of the deformed object; a rigid object reports zero (it stores no elastic energy)."""
  if material.model is ElasticModel.RIGID:
    shape = np.shape(positions)[:-2]
    return StressSummary(
      von_mises=np.zeros((*shape, reference.num_elements)),
      stress_max=np.zeros(shape),
      strain_energy=np.zeros(shape),
    )
  state = elasticity.element_stress(material, reference, positions)
  return StressSummary(
    von_mises=state.von_mises,
    stress_max=state.von_mises.max(axis=-1),
    strain_energy=state.strain_energy,
  )
