"""tdcr_lib: learned shape estimation and shape-aware control of tendon-driven continuum robots.

The package face: the robot spec, the two rod models (the kinematic prior and the
tendon-mechanics truth), shape datasets, the Shape-NODE and its training, the
Control-NODE and its training, the two regimes (paper and lab), the robot interface with
the simulated robot and the closed loop, obstacles (:mod:`tdcr_lib.obstacles`), the study's
experiment toolkit, the comparison study's baseline shape models (:mod:`tdcr_lib.shape_baselines`)
and its scoring (:mod:`tdcr_lib.comparison`), the pretrained-model loader, the study runner and
the training sweep (:mod:`tdcr_lib.sweep`, ``python -m tdcr_lib sweep``). The hardware layer is
:mod:`tdcr_lib.hardware`, the PyBullet twin :mod:`tdcr_lib.sim`.
"""

from . import comparison, obstacles, study, sweep, trajectories
from ._version import __version__
from .checkpoint import CheckpointError, load_checkpoint
from .control_node import ControlNODE, ControlNODEConfig, ControlTrainConfig, train_control_node
from .data import DatasetError, ShapeDataset, load_dataset, make_dataset
from .obstacles import Cylinder, Sphere
from .pretrained import load_pretrained
from .prior import prior_shape
from .regime import Regime
from .report import fast_mode
from .robot import Observation, Robot, RobotError, SimRobot
from .shape import Shape
from .shape_baselines import ShapeMLP, ShapeMLPConfig, ShapeRNN, ShapeRNNConfig
from .shape_node import ShapeNODE, ShapeNODEConfig
from .shape_training import ShapeTrainConfig, shape_errors, train_shape_node
from .spec import RobotSpec, check_actions
from .tracking import TrackingResult, track
from .truth import solve_rod, tendon_tensions, truth_shape

__all__ = [
    "RobotSpec",
    "Shape",
    "prior_shape",
    "truth_shape",
    "solve_rod",
    "tendon_tensions",
    "make_dataset",
    "load_dataset",
    "ShapeDataset",
    "DatasetError",
    "check_actions",
    "fast_mode",
    "ShapeNODE",
    "ShapeNODEConfig",
    "ShapeTrainConfig",
    "train_shape_node",
    "shape_errors",
    "load_pretrained",
    "load_checkpoint",
    "CheckpointError",
    "ControlNODE",
    "ControlNODEConfig",
    "ControlTrainConfig",
    "train_control_node",
    "Observation",
    "Robot",
    "RobotError",
    "SimRobot",
    "track",
    "TrackingResult",
    "trajectories",
    "Regime",
    "study",
    "obstacles",
    "Sphere",
    "Cylinder",
    "ShapeMLP",
    "ShapeMLPConfig",
    "ShapeRNN",
    "ShapeRNNConfig",
    "comparison",
    "sweep",
    "__version__",
]
