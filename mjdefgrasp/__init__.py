"""mjdefgrasp: which parallel-jaw grasps of a deformable object are good, and by which measure.

Importing the package registers the co-rotational elasticity plugin with MuJoCo, so scene files
written by ``mjdefgrasp build`` load with ``mujoco.MjModel.from_xml_path``.
"""

from mjdefgrasp import elasticity as _elasticity  # noqa: F401  (registers the co-rotational plugin)
from mjdefgrasp.errors import InputError, SimulationError
from mjdefgrasp.material import ElasticModel, Material

__version__ = "0.1.0"

__all__ = ["ElasticModel", "InputError", "Material", "SimulationError", "__version__"]
