"""tdcr_lib: learned shape estimation and shape-aware control of tendon-driven continuum robots."""
from .spec import RobotSpec, check_actions
from .shape import Shape
from .prior import prior_shape
__version__ = "0.1.0"
from .truth import truth_shape
