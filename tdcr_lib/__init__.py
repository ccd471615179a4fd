"""tdcr_lib: learned shape estimation and shape-aware control of tendon-driven continuum robots.

The package face: the robot spec, the two rod models (the kinematic prior and the
tendon-mechanics truth), shape datasets and the study runner.
"""

__version__ = "0.1.0"

from .data import DatasetError, ShapeDataset, load_dataset, make_dataset
from .prior import prior_shape
from .report import fast_mode
from .shape import Shape
from .spec import RobotSpec, check_actions
from .truth import solve_rod, tendon_tensions, truth_shape

__all__ = ["RobotSpec", "Shape", "prior_shape", "truth_shape", "solve_rod", "tendon_tensions",
           "make_dataset", "load_dataset", "ShapeDataset", "DatasetError", "check_actions",
           "fast_mode", "__version__"]
