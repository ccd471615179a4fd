"""The study's experiment toolkit: run controllers over trajectories and runs in the same
loop, summarise them, and write the tables with the paper's numbers beside ours.

::

    ev = evaluate({"Jacobian (prior)": JacobianPolicy(spec), ...},
                  trajectories_at(period=10.0, dt=0.1),
                  lambda batch, seed: SimRobot(spec, regime=Regime.lab(), batch=batch, seed=seed),
                  n_runs=5, seed=0)
    ev.cell("Jacobian (prior)", "circle").rmse_mean      # mm, mean over runs, per axis
    write_table(ev, FIG / "table_x", title=..., paper=PAPER_TABLE2)

Every controller meets the same start states and the same robot seeds on a trajectory, so
the rows differ only by the controller.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from tqdm.auto import tqdm

from ..control import trajectories as tr
from ..control.tracking import TrackingResult, clearance_metrics, track, tracking_errors
from ..report import markdown_table, write_csv
from ..robots.robot import Robot

__all__ = [
    "PAPER_TABLE2",
    "PAPER_TABLE3",
    "paper_table",
    "TRAJECTORY_NAMES",
    "Cell",
    "Evaluation",
    "evaluate",
    "trajectories_at",
    "write_table",
    "save_table",
    "saturation_table",
    "describe_training",
    "Targets",
    "results_table",
    "tune_gain",
    "tune_classical",
    "classical_controller",
    "classical_controllers",
    "attach_policy",
    "CLASSICAL",
    "UNCOMPENSATED",
    "COMPENSATED",
    "OPEN_LOOP",
    "GAINS",
    "tuning_table",
    "AVOIDING",
    "AVOID_GAINS",
    "obstacle_scenarios",
    "SCENARIO_NAMES",
    "moved_obstacles",
    "avoiding_controller",
    "obstacle_score",
    "tune_avoidance",
    "obstacle_table",
    "obstacle_csv",
]

AXES = ("x", "y", "z")
TRAJECTORY_NAMES = {"circle": "Circle", "square": "Square", "s_shape": "S-shape", "ellipse": "Ellipse"}
PAPER_TABLE2 = {
    "circle": (4.432, 2.621, 1.77, 2.259, 1.840, 1.051),
    "square": (6.059, 2.332, 1.578, 3.577, 1.412, 0.963),
    "s_shape": (1.092, 2.854, 1.400, 1.150, 1.684, 0.996),
    "ellipse": (5.176, 2.822, 0.998, 2.584, 1.779, 0.724),
}
"""The paper's Table II (its simulator): RMSE x, y, z then STD x, y, z (mm) per trajectory."""
PAPER_TABLE3 = {
    "circle": (3.11, 3.41, 3.23, 3.81, 3.01, 3.021),
    "square": (5.04, 4.31, 4.81, 2.61, 3.72, 3.01),
    "s_shape": (2.12, 2.22, 1.83, 2.01, 2.04, 1.86),
    "ellipse": (3.16, 3.82, 2.18, 2.41, 2.79, 2.43),
}
"""The paper's Table III (its real robot), same layout."""


def trajectories_at(period: float, dt: float, names=tuple(TRAJECTORY_NAMES)) -> dict[str, np.ndarray]:
    """The four tracking trajectories sampled once per control period ``dt`` (s) over one
    ``period`` (s): ``round(period / dt)`` samples each."""
    n = int(round(period / dt))
    return {k: tr.TRAJECTORIES[k](n) for k in names}


@dataclass
class Cell:
    """One controller on one trajectory over ``n`` runs; metrics in mm."""

    results: list[TrackingResult]
    runs: list[dict[str, float]]
    """:func:`tracking_errors` of each run."""
    decision_ms: float

    def _axes(self, key: str) -> np.ndarray:
        return np.array([[r[f"{key}_{a}"] for a in AXES] for r in self.runs])  # (runs, 3)

    @property
    def rmse_mean(self) -> np.ndarray:
        """Per-axis RMSE, mean over runs ``(3,)``."""
        return self._axes("rmse").mean(0)

    @property
    def rmse_std(self) -> np.ndarray:
        """Per-axis RMSE, std over runs ``(3,)``."""
        return self._axes("rmse").std(0)

    @property
    def mean_rmse(self) -> float:
        """The mean over axes of the per-axis RMSE (mean over runs): one number per cell."""
        return float(self.rmse_mean.mean())

    @property
    def max_error(self) -> float:
        """The largest Euclidean tip error of any run and step."""
        return float(max(r["max_dist"] for r in self.runs))

    @property
    def errors(self) -> np.ndarray:
        """The Euclidean tip error of every run at every scored step ``(runs, T)`` (mm; NaN
        where a run has no tip)."""
        tips = np.concatenate([r.tips for r in self.results], 0)
        return np.linalg.norm(tips - self.results[0].targets[None], axis=-1) * 1e3

    def max_error_from(self, step: int) -> float:
        """The largest tip error of any run from scored step ``step`` on (mm): with ``step`` = 0
        it is :attr:`max_error`; a larger one leaves out the start of the motion, where the
        reference goes from standing to full speed in one period."""
        e = self.errors
        if not 0 <= int(step) < e.shape[1]:
            raise ValueError(f"step must be in [0, {e.shape[1]}), got {step}")
        return float(np.nanmax(e[:, int(step) :]))

    def at_bounds(self, bounds, tol: float = 1e-6) -> np.ndarray:
        """Whether any action the encoders read sits at its bound, at every run's scored step
        ``(runs, T)``: ``bounds (3n,)`` the action bounds (m, symmetric), ``tol`` (m) the margin."""
        acts = np.concatenate([r.actions for r in self.results], 0)  # (runs, T, 3n)
        b = np.asarray(bounds, dtype=float).reshape(-1)
        if b.shape[0] != acts.shape[-1] or not np.all(np.isfinite(b)) or np.any(b <= 0):
            raise ValueError(f"bounds must be {acts.shape[-1]} positive finite values (m), got {b.tolist()}")
        if not tol >= 0:
            raise ValueError(f"tol must be >= 0 (m), got {tol}")
        return (np.abs(acts) >= b - tol).any(-1)

    @property
    def min_clearance(self) -> float:
        """The body's smallest clearance from an obstacle over every run and step (mm);
        NaN without obstacles."""
        return (
            float(min((r["min_clearance"] for r in self.runs), default=float("nan")))
            if "min_clearance" in self.runs[0]
            else float("nan")
        )

    @property
    def collisions(self) -> int:
        """Steps in collision, summed over the runs (0 without obstacles)."""
        return int(sum(r.get("collisions", 0) for r in self.runs))

    @property
    def start_collisions(self) -> int:
        """Runs that started in collision."""
        return int(sum(r.get("start_collisions", 0) for r in self.runs))

    @property
    def pooled(self) -> dict[str, float]:
        """:func:`tracking_errors` over every run's steps together."""
        tips = np.concatenate([r.tips for r in self.results], 0)
        return tracking_errors(tips, self.results[0].targets)


@dataclass
class Evaluation:
    """:func:`evaluate`'s cells by ``(controller, trajectory)``."""

    cells: dict[tuple[str, str], Cell] = field(default_factory=dict)

    @property
    def controllers(self) -> list[str]:
        return list(dict.fromkeys(c for c, _ in self.cells))

    @property
    def trajectories(self) -> list[str]:
        return list(dict.fromkeys(t for _, t in self.cells))

    def cell(self, controller: str, trajectory: str) -> Cell:
        return self.cells[(controller, trajectory)]

    def best(self, trajectory: str, among=None) -> str:
        """The controller (of ``among``, default all) with the lowest mean RMSE on ``trajectory``."""
        names = list(among) if among is not None else self.controllers
        return min(names, key=lambda c: self.cell(c, trajectory).mean_rmse)

    def mean_over_trajectories(self, controller: str) -> float:
        return float(np.mean([self.cell(controller, t).mean_rmse for t in self.trajectories]))

    def max_over_trajectories(self, controller: str) -> float:
        """The largest tip error of ``controller`` over every trajectory, run and step."""
        return max(self.cell(controller, t).max_error for t in self.trajectories)

    def summary(self, controller: str) -> tuple[float, float]:
        """``(mean RMSE over the trajectories, max error over them)``, mm: one table row's numbers."""
        return self.mean_over_trajectories(controller), self.max_over_trajectories(controller)


def evaluate(
    controllers: Mapping[str, object],
    trajectories: Mapping[str, np.ndarray],
    make_robot: Callable[[int, int], Robot],
    *,
    spec,
    n_runs: int,
    seed: int = 0,
    batched: bool = True,
    start_fraction: float = 0.3,
    settle_s: float = 5.0,
    close_robots: bool = True,
    progress: bool = True,
    obstacles=(),
    start_clearance: float = 0.005,
) -> Evaluation:
    """Every controller on every trajectory, ``n_runs`` runs each, for the robot ``spec``.

    ``make_robot(batch, seed)`` builds the robot; with ``batched`` the runs are one robot of
    ``batch = n_runs`` stepped together (``SimRobot``), else ``n_runs`` robots of batch 1 run
    one after another (the twin, hardware). Runs start from actions uniform within
    ``start_fraction`` of the bounds, then ``settle_s`` seconds steer toward the first point
    unscored (``round(settle_s / robot.dt)`` steps: 10 in the paper regime, 50 at 10 Hz, where
    the speed-limited servos need the time). A trajectory's start states and robot seeds are drawn
    from ``seed`` (batched: the starts, then one seed; one after another: a start and a seed
    per run) and shared by every controller, so the rows differ only by the controller.
    Each robot is closed after its run unless ``close_robots=False`` (a hardware connection
    that ``make_robot`` hands out again: close it yourself). With ``obstacles`` (those the
    robots hold), a start whose body (the truth model at the start actions, no payload) is
    within ``start_clearance`` (m) of one is drawn again from the same stream, so no run starts
    in collision."""
    if n_runs < 1:
        raise ValueError(f"n_runs must be at least 1, got {n_runs}")
    ev = Evaluation()
    rng = np.random.default_rng(seed)
    bounds = np.asarray(spec.action_bounds)
    n = spec.n_actions
    total = len(controllers) * len(trajectories) * (1 if batched else n_runs)
    bar = tqdm(total=total, disable=not progress, desc="evaluate", leave=False)

    def starts(k: int) -> torch.Tensor:
        a = rng.uniform(-start_fraction, start_fraction, (k, n)) * bounds
        if obstacles:
            from ..robots.obstacles import clearance
            from ..rods.truth import truth_shape

            for _ in range(100):
                pts = truth_shape(torch.from_numpy(a), spec).points.numpy()
                bad = clearance(pts, obstacles, spec.body_radius).min(-1) < start_clearance
                if not bad.any():
                    break
                a[bad] = rng.uniform(-start_fraction, start_fraction, (int(bad.sum()), n)) * bounds
            else:
                raise RuntimeError(
                    f"no start state within {start_fraction} of the bounds keeps "
                    f"{start_clearance * 1e3:.0f} mm from the obstacles after 100 draws"
                )
        return torch.from_numpy(a)

    for traj, ref in trajectories.items():
        if batched:
            draws = [(starts(n_runs), int(rng.integers(1 << 30)))]
        else:
            draws = [(starts(1), int(rng.integers(1 << 30))) for _ in range(n_runs)]
        for name, policy in controllers.items():
            results = []
            for start, robot_seed in draws:
                robot = make_robot(start.shape[0], robot_seed)
                try:
                    results.append(
                        track(policy, robot, ref, start_actions=start, settle=int(round(settle_s / robot.dt)))
                    )
                finally:
                    if close_robots:
                        robot.close()
                bar.update()
            runs = [
                {
                    **tracking_errors(r.tips[b : b + 1], r.targets),
                    **(
                        clearance_metrics(r.clearance[b : b + 1], r.start_clearance[b : b + 1])
                        if r.clearance is not None
                        else {}
                    ),
                }
                for r in results
                for b in range(r.tips.shape[0])
            ]
            ms = float(np.mean([r.seconds_per_step for r in results])) * 1e3
            ev.cells[(name, traj)] = Cell(results, runs, ms)
    bar.close()
    return ev


def tune_gain(
    make_policy: Callable[[float], object],
    reference: np.ndarray,
    make_robot: Callable[[int, int], Robot],
    gains,
    *,
    spec,
    n_runs: int,
    seed: int = 0,
    batched: bool = True,
) -> tuple[float, dict[float, Cell]]:
    """The gain of ``make_policy(gain)`` with the lowest mean RMSE on ``reference`` (a
    trajectory that is not evaluated), and each gain's :class:`Cell`."""
    cells = {}
    for g in gains:
        ev = evaluate(
            {"tuned": make_policy(float(g))},
            {"tuning": reference},
            make_robot,
            spec=spec,
            n_runs=n_runs,
            seed=seed,
            batched=batched,
            progress=False,
        )
        cells[float(g)] = ev.cell("tuned", "tuning")
    best = min(cells, key=lambda g: cells[g].mean_rmse)
    return best, cells


UNCOMPENSATED = ("Jacobian (prior)", "Jacobian (prior) + ff", "Jacobian (Shape-NODE)", "Jacobian (Shape-NODE) + ff")
"""The classical feedback controllers without a model of the actuation."""
COMPENSATED = "compensated Jacobian (Shape-NODE)"
OPEN_LOOP = "open-loop J+ (Shape-NODE)"
CLASSICAL = (*UNCOMPENSATED, COMPENSATED, OPEN_LOOP)
"""Every classical row of the tracking tables."""


def best_uncompensated(ev, trajectory: str) -> str:
    """The uncompensated law (:data:`UNCOMPENSATED`) with the lowest mean RMSE on ``trajectory``
    in ``ev``: the reference of the lab policy's 0.7x target, picked per trajectory (notebooks 03
    and 05 alike)."""
    rows = [c for c in UNCOMPENSATED if c in ev.controllers]
    if not rows:
        raise ValueError(f"no uncompensated law among the rows {list(ev.controllers)}")
    return min(rows, key=lambda c: ev.cell(c, trajectory).mean_rmse)


LAB_POLICY_TARGETS = {
    "to_uncompensated": 0.7,
    "to_compensated": 1.0,
    "max_error_mm": 3.0,
    "fast_max_error_mm": 5.0,
    "payload_ratio": 1.25,
    "paper_to_baseline": 1.1,
    "paper_max_error_mm": 2.0,
    "training_min": 45.0,
}
"""The lab Control-NODE's targets (issue 11), one definition for notebooks 03 and 05 and the
selection set (``lab-candidates --selection``). Per trajectory at the 10 s period: its RMSE at
most ``to_uncompensated`` x the best uncompensated law's (:func:`best_uncompensated`) and
``to_compensated`` x the compensated Jacobian's, its max error at most ``max_error_mm``. At the
speed sweep's fastest period its max error at most ``fast_max_error_mm``; the 20 g helix's RMSE
at most ``payload_ratio`` x the 0 g one's. In the paper regime the better of the two policies
at most ``paper_to_baseline`` x the best baseline, its max error at most
``paper_max_error_mm``. The full training at most ``training_min`` minutes on 2 cores."""


@dataclass(frozen=True)
class TrackingTargets:
    """A policy's tracking numbers against :data:`LAB_POLICY_TARGETS`, per trajectory of an
    evaluation (:func:`tracking_targets`): the best uncompensated law (``laws``), the RMSE over
    that law's and over the compensated Jacobian's, and the max error (mm)."""

    trajectories: tuple[str, ...]
    laws: tuple[str, ...]
    to_uncompensated: tuple[float, ...]
    to_compensated: tuple[float, ...]
    max_error: tuple[float, ...]

    @property
    def checks(self) -> list[bool]:
        """Whether each number meets its target: the ratios to the uncompensated laws, then to
        the compensated Jacobian, then the max errors, each in trajectory order."""
        lim = LAB_POLICY_TARGETS
        return (
            [u <= lim["to_uncompensated"] for u in self.to_uncompensated]
            + [c <= lim["to_compensated"] for c in self.to_compensated]
            + [m <= lim["max_error_mm"] for m in self.max_error]
        )

    @property
    def met(self) -> int:
        return sum(self.checks)

    @property
    def total(self) -> int:
        return 3 * len(self.trajectories)


def tracking_targets(ev, name: str, reference=None) -> TrackingTargets:
    """``name``'s :class:`TrackingTargets` in the evaluation ``ev``; the rows it is compared with
    (the best uncompensated law per trajectory, :func:`best_uncompensated`, and the compensated
    Jacobian) are read from ``reference`` (default ``ev``; another evaluation of the same runs)."""
    ref = ev if reference is None else reference
    trajs = tuple(ev.trajectories)
    laws = tuple(best_uncompensated(ref, t) for t in trajs)
    rmse = [ev.cell(name, t).mean_rmse for t in trajs]
    return TrackingTargets(
        trajs,
        laws,
        tuple(r / ref.cell(u, t).mean_rmse for r, u, t in zip(rmse, laws, trajs)),
        tuple(r / ref.cell(COMPENSATED, t).mean_rmse for r, t in zip(rmse, trajs)),
        tuple(ev.cell(name, t).max_error for t in trajs),
    )


GAINS = (0.5, 0.7, 0.85, 1.0, 1.15, 1.3)
"""The gain grid of :func:`tune_classical`."""


def attach_policy(
    policy,
    shape_model,
    regime,
    *,
    servo_tau: float | None = None,
    backlash: float | None = None,
    jacobian_net=None,
):
    """``policy.attach(shape_model, regime, ...)`` as the studies deploy a lab-variant
    Control-NODE: a policy told its plant gets ``servo_tau``, and a residual policy (a
    ``base_law``) ``servo_tau`` and the band ``backlash`` (m), and its law the Jacobian of
    ``jacobian_net`` where given (a :class:`~tdcr_lib.learning.jacobian_net.JacobianNet`; else
    central differences on ``shape_model``); what is not given is identified on a simulated robot
    of ``regime`` as the lab identifies it (the lag by a step response, the band by a reversal
    test). Returns the policy."""
    from ..control.controllers import identify_backlash, identify_servo_lag
    from ..robots.robot import SimRobot

    residual = policy.config.base_law != "none"
    if (policy.config.plant_input or residual) and servo_tau is None:
        servo_tau = identify_servo_lag(SimRobot(policy.spec, regime=regime))["tau"]
    if residual and backlash is None:
        backlash = identify_backlash(SimRobot(policy.spec, regime=regime))["band"]
    kw = {"backlash": backlash} if residual else {}
    if jacobian_net is not None:  # a policy without a base law refuses it (attach says so)
        kw["jacobian_net"] = jacobian_net
    return policy.attach(shape_model, regime, servo_tau=servo_tau, **kw)


def classical_controller(
    name: str,
    spec,
    shape_model,
    *,
    gain: float = 1.0,
    regime=None,
    servo_tau: float = 0.0,
    avoid_gain: float | None = None,
    backlash: float = 0.0,
    jacobian_net=None,
    offset_weight: float = 1.0,
    offset_gate: float | None = None,
):
    """The classical row ``name`` (one of :data:`CLASSICAL`) as a :class:`JacobianPolicy`.
    The compensated one is given what a lab knows: ``regime.dt``, its speed limits and its
    latency, and the nominal ``servo_tau`` identified from a step response; with ``backlash``
    (m, a band identified by a reversal test) it also inverts the backlash. The Shape-NODE
    rows take ``shape_model`` as :func:`~tdcr_lib.control.controllers.jacobian_model` does: its
    compiled engine where it has one (Jacobian by central differences), a torch model to autograd;
    with ``jacobian_net`` (a :class:`~tdcr_lib.learning.jacobian_net.JacobianNet`) the compensated
    row takes its Jacobian from that network instead; with ``offset_weight`` below 1 it reads each
    frame through the model, its offset filtered (gated by ``offset_gate``, the camera noise's
    multiple; :class:`~tdcr_lib.control.controllers.JacobianPolicy`)."""
    from ..control.controllers import JacobianPolicy, compensated_law, jacobian_model
    from ..robots.regime import Regime

    regime = regime or Regime.paper()
    kw: dict = {} if avoid_gain is None else {"avoid": True, "avoid_gain": avoid_gain}  # null-space avoidance
    model = None
    if "Shape-NODE" in name:
        model, jac = jacobian_model(shape_model)
        kw.update(jac)
    if (offset_weight != 1.0 or offset_gate is not None) and name != COMPENSATED:
        raise ValueError(
            f"the offset filter (offset_weight={offset_weight}, offset_gate={offset_gate}) is for the compensated "
            f"row only, not {name!r}"
        )
    if name == OPEN_LOOP:
        return JacobianPolicy(spec, model, feedback=False, **kw)
    if name == COMPENSATED:
        if jacobian_net is not None:
            kw["jacobian_net"] = jacobian_net
        if offset_weight != 1.0:
            kw["offset_weight"] = offset_weight
        if offset_gate is not None:
            kw["offset_gate"] = offset_gate
        return compensated_law(spec, model, regime, gain=gain, servo_tau=servo_tau, backlash=backlash, **kw)
    if jacobian_net is not None:
        raise ValueError(f"jacobian_net is for the compensated row only, not {name!r}")
    if backlash:
        raise ValueError(f"backlash={backlash} is for the compensated row only, not {name!r}")
    if name in UNCOMPENSATED:
        return JacobianPolicy(spec, model, gain=gain, feedforward=name.endswith("+ ff"), **kw)
    raise ValueError(f"unknown classical controller {name!r}; known: {list(CLASSICAL)}")


def tune_classical(
    spec,
    shape_model,
    reference: np.ndarray,
    make_robot: Callable[[int, int], Robot],
    *,
    regime,
    servo_tau: float,
    gains=GAINS,
    n_runs: int = 3,
    seed: int = 0,
    batched: bool = True,
) -> tuple[dict[str, float], dict[str, dict[float, Cell]]]:
    """Tune the gain of every classical feedback row on ``reference`` (not an evaluated
    trajectory): returns the chosen gain per row and every gain's :class:`Cell`."""
    chosen, cells = {}, {}
    for name in (*UNCOMPENSATED, COMPENSATED):
        chosen[name], cells[name] = tune_gain(
            lambda g, name=name: classical_controller(
                name, spec, shape_model, gain=g, regime=regime, servo_tau=servo_tau
            ),
            reference,
            make_robot,
            gains,
            spec=spec,
            n_runs=n_runs,
            seed=seed,
            batched=batched,
        )
    return chosen, cells


def classical_controllers(
    spec, shape_model, gains: Mapping[str, float], *, regime=None, servo_tau: float = 0.0
) -> dict[str, object]:
    """Every row of :data:`CLASSICAL`, with the tuned ``gains``."""
    return {
        name: classical_controller(
            name, spec, shape_model, gain=gains.get(name, 1.0), regime=regime, servo_tau=servo_tau
        )
        for name in CLASSICAL
    }


def tuning_table(cells: Mapping[str, Mapping[float, Cell]], chosen: Mapping[str, float]) -> str:
    """Markdown: mean RMSE (mm) of each classical row at each gain; the chosen gain in bold."""
    gains = sorted({g for c in cells.values() for g in c})
    lines = [
        "| controller | " + " | ".join(f"K = {g:g}" for g in gains) + " | chosen |",
        "|" + "---|" * (len(gains) + 2),
    ]
    for name, by_gain in cells.items():
        vals = [
            (f"**{by_gain[g].mean_rmse:.3f}**" if g == chosen[name] else f"{by_gain[g].mean_rmse:.3f}")
            if g in by_gain
            else "—"
            for g in gains
        ]
        lines.append(f"| {name} | " + " | ".join(vals) + f" | {chosen[name]:g} |")
    return "\n".join(lines) + "\n"


class Targets:
    """An issue's targets as a notebook checks them: each recorded with its measured number and
    whether it is met, so that the table says **not met** where a target is missed instead of
    the notebook stopping there; :meth:`table` is that table."""

    def __init__(self) -> None:
        self.rows: list[list[str]] = []

    def check(self, name: str, measured: str, ok: bool, target: str = "") -> bool:
        """Record a target whose test is ``ok``; ``measured`` and ``target`` are its text."""
        self.rows.append([name, measured, target, "met" if ok else "**not met**"])
        return bool(ok)

    def at_most(self, name: str, value: float, limit: float, unit: str = "") -> bool:
        """Record ``value <= limit`` (a NaN value is not met)."""
        value = float(value)
        return self.check(name, f"{value:.3f}{unit}", bool(value <= limit), f"<= {limit:.3f}{unit}")

    @property
    def missed(self) -> list[str]:
        return [r[0] for r in self.rows if r[3] != "met"]

    def table(self, header: str = "target") -> str:
        return markdown_table([header, "measured", "target", ""], self.rows)


def describe_training(meta: Mapping) -> str:
    """One line on how a shipped model was trained, from its checkpoint metadata: iterations,
    wall time, machine, commit and the best validation number it recorded."""
    m, machine = meta.get("metrics", {}), meta.get("machine", {})
    best = {k: v for k, v in m.items() if k.startswith("best_val")}
    minutes, ms = m.get("seconds_total", float("nan")) / 60, m.get("seconds_per_iteration", float("nan")) * 1e3
    return (
        f"{meta.get('train_config', {}).get('iterations', '?')} iterations, {minutes:.1f} min ({ms:.0f} "
        f"ms/iteration) on {machine.get('cpu', '?')} ({machine.get('cores', '?')} cores), commit "
        f"{meta.get('git_commit', 'unknown')}" + "".join(f"; {k.replace('_', ' ')} {v:.3f}" for k, v in best.items())
    )


def paper_table(ev: Evaluation, controller: str, paper: Mapping[str, tuple], names=TRAJECTORY_NAMES) -> str:
    """Markdown in the layout of the paper's Tables II and III: ``controller``'s RMSE and STD
    per axis on each trajectory of ``ev`` (pooled over runs) beside the paper's six numbers."""
    rows = []
    for t in ev.trajectories:
        m = ev.cell(controller, t).pooled
        rows.append([names.get(t, t), *(m[f"rmse_{a}"] for a in AXES), *(m[f"std_{a}"] for a in AXES), *paper[t]])
    return markdown_table(
        ["trajectory", "RMSE x̃", "ỹ", "z̃", "STD x̃", "ỹ", "z̃", "paper RMSE x̃", "ỹ", "z̃", "paper STD x̃", "ỹ", "z̃"],
        rows,
    )


def saturation_table(ev: Evaluation, controllers, bounds, names=TRAJECTORY_NAMES) -> str:
    """Markdown: for each trajectory and each of ``controllers``, the share of scored steps
    (over every run) with an action at its bound (:meth:`Cell.at_bounds`), and the largest tip
    error on those steps and on the others (mm; "—" where there are none). A redundant robot
    (3n tendons, a 3-D tip) leaves a controller free to drift along the tip's null space; a
    tendon at its bound then no longer helps the tip."""

    def worst(err: np.ndarray, mask: np.ndarray) -> str:
        return f"{np.nanmax(err[mask]):.2f}" if mask.any() else "—"

    rows = []
    for t in ev.trajectories:
        for c in controllers:
            cell = ev.cell(c, t)
            sat, err = cell.at_bounds(bounds), cell.errors
            rows.append([names.get(t, t), c, f"{100 * sat.mean():.1f}", worst(err, sat), worst(err, ~sat)])
    return markdown_table(
        ["trajectory", "controller", "steps at a bound (%)", "max error there (mm)", "max error elsewhere (mm)"], rows
    )


def save_table(stem: str | Path, title: str, header: list[str], rows: list[list], *, notes: str = "") -> str:
    """Write ``rows`` as ``<stem>.md`` (a ``# title`` line, the table, ``notes``) and ``<stem>.csv``
    (the header made column names; floats with 6 decimals); returns the markdown table."""
    if any(len(r) != len(header) for r in rows):
        raise ValueError(f"save_table {stem}: every row needs {len(header)} values ({header})")
    md = markdown_table(header, rows)
    stem = Path(stem)
    stem.with_suffix(".md").write_text(f"# {title}\n\n" + md + (f"\n{notes.rstrip()}\n" if notes else ""))
    col = lambda h: re.sub(r"[^a-z0-9]+", "_", h.lower()).strip("_")  # noqa: E731
    write_csv(stem.with_suffix(".csv"), [col(h) for h in header], rows)
    return md


def _pm(mean: float, std: float) -> str:
    return f"{mean:.3f} ± {std:.3f}"


def results_table(
    ev: Evaluation, *, paper: Mapping[str, tuple] | None = None, paper_label: str = "paper (its Control-NODE)"
) -> str:
    """Markdown: a row per (trajectory, controller): RMSE x / y / z (mean ± std over runs),
    their mean, the max error and the decision time; the paper's RMSE row per trajectory.
    The best mean RMSE of each trajectory is in bold."""
    header = ["trajectory", "controller", "RMSE x", "RMSE y", "RMSE z", "mean RMSE", "max error", "decision (ms)"]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for t in ev.trajectories:
        best = ev.best(t)
        for c in ev.controllers:
            cell = ev.cell(c, t)
            mean = f"{cell.mean_rmse:.3f}"
            lines.append(
                "| "
                + " | ".join(
                    [TRAJECTORY_NAMES.get(t, t), c]
                    + [_pm(m, s) for m, s in zip(cell.rmse_mean, cell.rmse_std)]
                    + [f"**{mean}**" if c == best else mean, f"{cell.max_error:.2f}", f"{cell.decision_ms:.1f}"]
                )
                + " |"
            )
        if paper is not None and t in paper:
            p = paper[t]
            lines.append(
                "| "
                + " | ".join(
                    [
                        TRAJECTORY_NAMES.get(t, t),
                        paper_label,
                        *(f"{v:.3f}" for v in p[:3]),
                        f"{np.mean(p[:3]):.3f}",
                        "—",
                        "—",
                    ]
                )
                + " |"
            )
    return "\n".join(lines) + "\n"


def write_table(
    ev: Evaluation,
    stem: str | Path,
    *,
    title: str,
    paper: Mapping[str, tuple] | None = None,
    extra: Mapping[str, object] | None = None,
    note: str = "",
    paper_label: str = "paper (its Control-NODE)",
) -> str:
    """``stem.md`` (title, ``note``, :func:`results_table`) and ``stem.csv`` (a row per cell: per-axis
    RMSE mean and std over runs, mean RMSE, max error, decision time, runs; ``extra``
    columns with the same value on every row). Returns the markdown table."""
    stem = Path(stem)
    table = results_table(ev, paper=paper, paper_label=paper_label)
    stem.with_suffix(".md").write_text(f"# {title}\n\n" + (note.rstrip() + "\n\n" if note else "") + table)
    extra = dict(extra or {})
    cols = [
        "trajectory",
        "controller",
        *(f"rmse_{a}_mm" for a in AXES),
        *(f"rmse_{a}_std_mm" for a in AXES),
        "mean_rmse_mm",
        "max_error_mm",
        "decision_ms",
        "runs",
        *extra,
    ]
    rows = [
        [
            t,
            c,
            *(float(v) for v in cell.rmse_mean),
            *(float(v) for v in cell.rmse_std),
            float(cell.mean_rmse),
            float(cell.max_error),
            f"{cell.decision_ms:.4f}",
            len(cell.runs),
            *extra.values(),
        ]
        for (c, t), cell in ev.cells.items()
    ]
    write_csv(stem.with_suffix(".csv"), cols, rows)
    return table


# ---------------------------------------------------------------------------- obstacles (notebook 04)
AVOIDING = "compensated Jacobian + null-space avoidance (Shape-NODE)"
"""The classical whole-body baseline: the compensated Jacobian with ``avoid=True``."""
AVOID_GAINS = (0.002, 0.004, 0.008, 0.016, 0.032, 0.064)
"""The grid of :func:`tune_avoidance` (the null-space gain ``k_o``)."""


def obstacle_scenarios() -> dict[str, tuple[str, tuple]]:
    """The four obstacle scenarios of notebook 04, after the paper's figure "obs" (which gives
    no positions): ``name -> (trajectory, obstacles)``. Each obstacle sits where the body of
    the obstacle-free lab Control-NODE passes on that trajectory at the lab regime's 10 s
    period: at least 4 mm (about half the body's radius) into its body in every run notebook
    04 scores (seed 0, 1 and 5 runs: :func:`~tdcr_lib.experiments.obstacle_study.free_bodies`),
    while the reference keeps at least 25 mm from it and the robot's fixed base 10 mm (the
    margin a body that makes room keeps), so that the tip can follow the reference while the
    body must make room. Placed by :func:`~tdcr_lib.experiments.obstacle_study.place_obstacle`
    (the smallest move on a 1 mm grid) for the lab policy of the pause recipe, from the
    positions read off the second recipe's policy, which the third's body passed 5.9 mm clear
    of (circle above) or grazed (the squares: 18 and 13 collision steps of 2500; ``7cdf74f``):
    the circle-above sphere moved 19 mm (14, 11, 6), the square's sphere 9 mm (1, 8, 4), the
    post 12 mm (7, 8, 6); the circle-beside sphere stayed. Notebook 04, section 1, checks that
    they still are where :func:`place_obstacle` puts them."""
    from ..robots.obstacles import Cylinder, Sphere

    return {
        "circle_above": ("circle", (Sphere((-0.007, -0.020, 0.067), 0.010),)),
        "circle_beside": ("circle", (Sphere((0.018, -0.022, 0.070), 0.010),)),
        "square_above": ("square", (Sphere((0.009, -0.024, 0.072), 0.009),)),
        "square_post": ("square", (Cylinder((0.012, -0.022), 0.006, z_max=0.076),)),
    }


SCENARIO_NAMES = {
    "circle_above": "Circle above a sphere",
    "circle_beside": "Circle beside a sphere",
    "square_above": "Square above a sphere",
    "square_post": "Square beside a post",
}


def moved_obstacles(
    obstacles: tuple, rng: np.random.Generator, *, turn_deg: float = 25.0, lift: float = 0.008
) -> tuple:
    """``obstacles`` turned about the robot's axis by an angle uniform in ``+-turn_deg`` and
    lifted by ``+-lift`` (m): the unseen positions of notebook 04 (inside the training region:
    on the body's path, off the reference)."""
    a = np.deg2rad(rng.uniform(-turn_deg, turn_deg))
    dz = rng.uniform(-lift, lift)
    return tuple(o.moved((0.0, 0.0, dz), turn=a) for o in obstacles)


def avoiding_controller(spec, shape_model, *, gain: float, avoid_gain: float, regime, servo_tau: float):
    """:data:`AVOIDING` as a :class:`JacobianPolicy` (the compensated law plus the null-space term)."""
    return classical_controller(
        COMPENSATED, spec, shape_model, gain=gain, regime=regime, servo_tau=servo_tau, avoid_gain=avoid_gain
    )


def obstacle_score(cell: Cell) -> float:
    """How :func:`tune_avoidance` ranks a gain: the mean RMSE (mm) plus 10 per collision step
    and 1 per mm of the least clearance below 5 mm."""
    return cell.mean_rmse + 10.0 * cell.collisions + max(0.0, 5.0 - cell.min_clearance)


def tune_avoidance(
    make_policy: Callable[[float], object],
    reference: np.ndarray,
    make_robot: Callable[[int, int], Robot],
    gains=AVOID_GAINS,
    *,
    spec,
    n_runs: int,
    seed: int = 0,
    obstacles=(),
) -> tuple[float, dict[float, Cell]]:
    """The null-space gain with the lowest :func:`obstacle_score` on ``reference`` with its
    ``obstacles`` (a scenario no table evaluates)."""
    cells = {}
    for g in gains:
        ev = evaluate(
            {"tuned": make_policy(float(g))},
            {"tuning": reference},
            make_robot,
            spec=spec,
            n_runs=n_runs,
            seed=seed,
            progress=False,
            obstacles=obstacles,
        )
        cells[float(g)] = ev.cell("tuned", "tuning")
    return min(cells, key=lambda g: obstacle_score(cells[g])), cells


def obstacle_table(evs: Mapping[str, Evaluation], *, names: Mapping[str, str] | None = None) -> str:
    """Markdown: per scenario and controller, the mean RMSE (mm, mean over axes and runs), the
    max error, the least clearance (mm, over runs and steps), the steps in collision (summed
    over the runs, of ``runs x steps``) and the decision time. ``evs``: scenario -> its one-trajectory
    :class:`Evaluation`."""
    names = names or SCENARIO_NAMES
    lines = [
        "| scenario | controller | mean RMSE | max error | min clearance | collision steps | decision (ms) |",
        "|---|---|---|---|---|---|---|",
    ]
    for sc, ev in evs.items():
        (traj,) = ev.trajectories
        for c in ev.controllers:
            cell = ev.cell(c, traj)
            steps = sum(r.tips.shape[0] * r.tips.shape[1] for r in cell.results)
            lines.append(
                f"| {names.get(sc, sc)} | {c} | {cell.mean_rmse:.3f} | {cell.max_error:.2f} | "
                f"{cell.min_clearance:.1f} | {cell.collisions} / {steps} | {cell.decision_ms:.1f} |"
            )
    return "\n".join(lines) + "\n"


def obstacle_csv(evs: Mapping[str, Evaluation], path: str | Path, **extra) -> None:
    """The cells of :func:`obstacle_table` as CSV (``extra`` columns on every row)."""
    cols = [
        "scenario",
        "trajectory",
        "controller",
        "mean_rmse_mm",
        "max_error_mm",
        "min_clearance_mm",
        "collision_steps",
        "start_collisions",
        "runs",
        *extra,
    ]
    rows = []
    for sc, ev in evs.items():
        (traj,) = ev.trajectories
        for c in ev.controllers:
            cell = ev.cell(c, traj)
            rows.append(
                [
                    sc,
                    traj,
                    c,
                    float(cell.mean_rmse),
                    float(cell.max_error),
                    float(cell.min_clearance),
                    cell.collisions,
                    cell.start_collisions,
                    len(cell.runs),
                    *extra.values(),
                ]
            )
    write_csv(path, cols, rows)
