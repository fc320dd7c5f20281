"""2 s squeeze to 10 F_p and hold of the spheroid at every paper modulus, production step, without NaN
(see test_elasticity_squeeze.py)."""

from __future__ import annotations

import pytest

from mjdefgrasp import elasticity
from mjdefgrasp.material import PAPER_MODULI

from _primitive_squeeze import check_primitive_squeeze

pytestmark = pytest.mark.skipif(not elasticity.is_available(), reason="plugin library not built")


@pytest.mark.slow
@pytest.mark.parametrize("young", PAPER_MODULI)
def test_spheroid_squeeze_and_hold_is_stable(young):
  check_primitive_squeeze("spheroid", young)
