"""tdcr_lib: learned shape estimation and shape-aware control of tendon-driven continuum robots.

The package face re-exports what a user needs (``from tdcr_lib import ShapeNODE,
load_pretrained, SimRobot, track, ...``). The code is grouped by layer, each layer importing
only from the ones above it in this list:

===================  ===========================================================================
``tdcr_lib.rods``    the robot spec, ``Shape``, the kinematic prior (paper eqs. 1-3) and the
                     tendon-mechanics truth rod
``.learning``        the Shape-NODE (eqs. 4-9) and its loss ``Loss_1``, the baseline shape models,
                     datasets, training, checkpoints
``.robots``          the ``Robot`` interface, the paper and lab regimes, obstacles, the PyBullet
                     twin, the hardware layer (``.robots.hardware``)
``.control``         the Control-NODE (eqs. 11-12: the policy ODE and the MPC-fashion ``Loss_2``,
                     called "eq. 13" in the issues), the Jacobian baselines, ``track()``
``.experiments``     the experiment toolkit (``study``), the comparison, the sweep, ``reproduce``,
                     the benchmarks
===================  ===========================================================================

Top-level modules: :mod:`.report` (paths, provenance, result sections), :mod:`.pretrained`
(``load_pretrained``). The module paths of version 0.1 (``tdcr_lib.shape_node``,
``tdcr_lib.hardware``, ...) still import: they name the same modules as their new paths.
"""

from ._version import __version__
from .control import trajectories
from .control.control_node import ControlNODE, ControlNODEConfig, ControlTrainConfig, train_control_node
from .control.tracking import TrackingResult, track
from .experiments import comparison, study, sweep
from .learning.checkpoint import CheckpointError, load_checkpoint
from .learning.data import DatasetError, ShapeDataset, load_dataset, make_dataset
from .learning.shape_baselines import ShapeMLP, ShapeMLPConfig, ShapeRNN, ShapeRNNConfig
from .learning.shape_node import ShapeNODE, ShapeNODEConfig
from .learning.shape_training import ShapeTrainConfig, shape_errors, train_shape_node
from .pretrained import load_pretrained
from .report import fast_mode
from .robots import obstacles
from .robots.obstacles import Cylinder, Sphere
from .robots.regime import Regime
from .robots.robot import Observation, Robot, RobotError, SimRobot
from .rods.prior import prior_shape
from .rods.shape import Shape
from .rods.spec import RobotSpec, check_actions
from .rods.truth import solve_rod, tendon_tensions, truth_shape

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


# ---------------------------------------------------------------- version 0.1's module paths
def _install_old_paths() -> None:
    """``import tdcr_lib.shape_node`` (a flat path of version 0.1) gives the module now at
    ``tdcr_lib.learning.shape_node``: the same module object, so patches and isinstance agree."""
    import importlib
    import importlib.abc
    import importlib.util
    import sys

    moved = {
        **dict.fromkeys(("spec", "shape", "prior", "truth", "_rod_kernel"), "rods"),
        **dict.fromkeys(
            (
                "odesolve",
                "_node_kernel",
                "shape_node",
                "shape_baselines",
                "data",
                "shape_training",
                "optim",
                "checkpoint",
            ),
            "learning",
        ),
        **dict.fromkeys(("robot", "regime", "obstacles", "sim", "hardware"), "robots"),
        **dict.fromkeys(
            ("controllers", "control_node", "control_lab", "control_obstacle", "tracking", "trajectories"), "control"
        ),
        **dict.fromkeys(("study", "comparison", "sweep", "bench", "runner", "readme", "animation"), "experiments"),
    }

    class _Alias(importlib.abc.Loader):
        def __init__(self, target: str) -> None:
            self.target = target

        def create_module(self, spec):
            return importlib.import_module(self.target)

        def exec_module(self, module) -> None:  # already executed under its own name
            pass

    class _OldPaths(importlib.abc.MetaPathFinder):
        def find_spec(self, fullname, path=None, target=None):
            parts = fullname.split(".")
            if len(parts) < 2 or parts[0] != __name__ or parts[1] not in moved:
                return None
            new = ".".join([__name__, moved[parts[1]], *parts[1:]])
            return importlib.util.spec_from_loader(fullname, _Alias(new))

    if not any(type(f).__name__ == "_OldPaths" for f in sys.meta_path):
        sys.meta_path.insert(0, _OldPaths())  # before the path finder, which would load a second copy


_install_old_paths()
