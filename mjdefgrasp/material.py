"""Object materials: elastic model, moduli, density, friction, damping (SI units throughout)."""

from __future__ import annotations

import dataclasses
import enum
import math

from mjdefgrasp.errors import InputError


class ElasticModel(enum.Enum):
  """Constitutive model of the object's tetrahedral elements."""

  COROTATIONAL = "corotational"  # linear co-rotational FEM, the DefGraspSim model (plugin)
  STVK = "stvk"  # MuJoCo's native Saint Venant-Kirchhoff
  NEOHOOKEAN = "neohookean"  # MuJoCo's stable Neo-Hookean (mjsFlex.elastic3d = 1)
  RIGID = "rigid"  # the convex-decomposition rigid twin, a baseline the paper argues against

  @classmethod
  def parse(cls, name: str | ElasticModel) -> ElasticModel:
    if isinstance(name, ElasticModel):
      return name
    try:
      return cls(name.strip().lower())
    except ValueError:
      choices = ", ".join(m.value for m in cls)
      raise InputError(f"unknown material model {name!r}; choose one of {choices}") from None


@dataclasses.dataclass(frozen=True, kw_only=True)
class Material:
  """A homogeneous isotropic material.

  Attributes:
    model: elastic model of the elements.
    young: Young's modulus E [Pa], > 0.
    poisson: Poisson's ratio ν [-], in [0, 0.5).
    density: mass density ρ [kg/m³], > 0; object mass = ρ · tetrahedral volume.
    friction: Coulomb friction coefficient μ [-], ≥ 0 (object side of every contact).
    damping: Rayleigh stiffness-proportional damping [s], ≥ 0 (MuJoCo's elasticity/damping).
  """

  model: ElasticModel = ElasticModel.COROTATIONAL
  young: float = 2e5
  poisson: float = 0.3
  density: float = 1000.0
  friction: float = 0.7
  damping: float = 0.002

  def __post_init__(self):
    object.__setattr__(self, "model", ElasticModel.parse(self.model))
    for name in ("young", "poisson", "density", "friction", "damping"):
      value = float(getattr(self, name))
      if not math.isfinite(value):
        raise InputError(f"material {name} must be a finite number, got {value}")
      object.__setattr__(self, name, value)
    if self.young <= 0:
      raise InputError(f"Young's modulus must be > 0 Pa, got {self.young:g}")
    if not 0.0 <= self.poisson < 0.5:
      raise InputError(f"Poisson's ratio must be in [0, 0.5), got {self.poisson:g}")
    if self.density <= 0:
      raise InputError(f"density must be > 0 kg/m^3, got {self.density:g}")
    if self.friction < 0:
      raise InputError(f"friction coefficient must be >= 0, got {self.friction:g}")
    if self.damping < 0:
      raise InputError(f"damping must be >= 0 s, got {self.damping:g}")

  @property
  def lame_mu(self) -> float:
    """Shear modulus μ = E / (2(1 + ν)) [Pa]."""
    return self.young / (2.0 * (1.0 + self.poisson))

  @property
  def lame_lambda(self) -> float:
    """First Lamé parameter λ = Eν / ((1 + ν)(1 − 2ν)) [Pa]."""
    return self.young * self.poisson / ((1.0 + self.poisson) * (1.0 - 2.0 * self.poisson))

  def with_young(self, young: float) -> Material:
    return dataclasses.replace(self, young=young)


# DefGraspSim's materials (paper, appendix "Finite Element Simulation Details").
PAPER_MODULI: tuple[float, ...] = (2e4, 2e5, 2e6, 2e9)
PAPER_MATERIAL = Material(young=2e5, poisson=0.3, density=1000.0, friction=0.7)
