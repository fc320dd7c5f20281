"""2 s squeeze to 10 F_p and hold of the spheroid and the cup at every paper modulus, production
step, without NaN (see test_elasticity_squeeze.py; a file apart so a parallel run puts these
eight ~1.5 min cases on another worker than the prism's)."""

from __future__ import annotations

import pytest

from mjdefgrasp import elasticity
from mjdefgrasp.material import PAPER_MODULI

from _primitive_squeeze import check_primitive_squeeze

pytestmark = pytest.mark.skipif(not elasticity.is_available(), reason="plugin library not built")


@pytest.mark.slow
@pytest.mark.parametrize("primitive", ["spheroid", "cup"])
@pytest.mark.parametrize("young", PAPER_MODULI)
def test_curved_primitive_squeeze_and_hold_is_stable(primitive, young):
  check_primitive_squeeze(primitive, young)
