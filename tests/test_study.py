"""The experiment toolkit: every row meets the same starts and seeds, the same seed gives
the same table, and the tables are written with the paper beside ours."""

from types import SimpleNamespace

import numpy as np
import pytest

from tdcr_lib import Regime, RobotSpec, SimRobot, study
from tdcr_lib import trajectories as tr
from tdcr_lib.control.controllers import JacobianPolicy

SPEC = RobotSpec.paper(3)


def _make(regime):
    return lambda batch, seed: SimRobot(SPEC, regime=regime, batch=batch, seed=seed)


def test_rows_share_starts_and_seeds_and_the_same_seed_gives_the_same_table(tmp_path):
    refs = {"circle": tr.circle(12), "square": tr.square(12)}
    rows = {"a": JacobianPolicy(SPEC), "b": JacobianPolicy(SPEC), "half": JacobianPolicy(SPEC, gain=0.5)}
    ev = study.evaluate(rows, refs, _make(Regime.lab()), spec=SPEC, n_runs=2, seed=3, progress=False)
    again = study.evaluate(rows, refs, _make(Regime.lab()), spec=SPEC, n_runs=2, seed=3, progress=False)
    for key, cell in ev.cells.items():
        assert cell.runs == again.cells[key].runs and len(cell.runs) == 2
    for t in refs:  # the same controller twice: the same numbers (same starts, same noise)
        assert ev.cell("a", t).runs == ev.cell("b", t).runs
        assert ev.cell("a", t).runs != ev.cell("half", t).runs
    cell = ev.cell("a", "circle")
    assert cell.mean_rmse == pytest.approx(np.mean([[r[f"rmse_{a}"] for a in "xyz"] for r in cell.runs]))
    assert cell.max_error == max(r["max_dist"] for r in cell.runs)
    assert cell.errors.shape == (2, 12) and cell.max_error_from(0) == pytest.approx(cell.max_error)
    late = cell.errors[:, 4:].max()  # the start of the motion left out
    assert cell.max_error_from(4) == pytest.approx(late) and late <= cell.max_error
    with pytest.raises(ValueError, match="step must be in"):
        cell.max_error_from(12)
    table = study.write_table(ev, tmp_path / "t", title="T", paper=study.PAPER_TABLE2, extra={"regime": "lab"})
    md, csv = (tmp_path / "t.md").read_text(), (tmp_path / "t.csv").read_text().splitlines()
    assert md.startswith("# T") and table in md and "paper (its Control-NODE)" in md and "| 4.432 |" in md
    assert len(csv) == 1 + 6 and csv[0].endswith(",runs,regime") and csv[1].startswith("circle,a,")
    assert md.count("**") == 2 * 2  # the best mean of each trajectory in bold
    with pytest.raises(ValueError, match="n_runs"):
        study.evaluate(rows, refs, _make(Regime.lab()), spec=SPEC, n_runs=0)


def test_tuning_picks_the_lowest_error_gain_and_every_classical_row_builds():
    best, cells = study.tune_gain(
        lambda g: JacobianPolicy(SPEC, gain=g),
        tr.helix(20),
        _make(Regime.lab()),
        (0.3, 1.0),
        spec=SPEC,
        n_runs=1,
        seed=0,
    )
    assert best == min(cells, key=lambda g: cells[g].mean_rmse) and set(cells) == {0.3, 1.0}
    rows = study.classical_controllers(
        SPEC, None, {n: 0.9 for n in study.CLASSICAL}, regime=Regime.lab(), servo_tau=0.15
    )
    assert list(rows) == list(study.CLASSICAL)
    assert rows[study.COMPENSATED].compensate and not rows[study.OPEN_LOOP].feedback
    assert rows["Jacobian (prior) + ff"].feedforward and rows["Jacobian (prior)"].gain == 0.9
    with pytest.raises(ValueError, match="unknown classical controller"):
        study.classical_controller("PID", SPEC, None)
    assert study.trajectories_at(10.0, 0.1)["circle"].shape == (100, 3)


def _cell(rmse: float, max_dist: float) -> study.Cell:
    run = {**{f"rmse_{a}": rmse for a in "xyz"}, **{f"std_{a}": 0.0 for a in "xyz"}, "max_dist": max_dist}
    return study.Cell(results=[], runs=[run], decision_ms=0.0)


PRIOR_FF, SHAPE_FF = "Jacobian (prior) + ff", "Jacobian (Shape-NODE) + ff"


def _lab_evaluation() -> study.Evaluation:
    """A lab-regime evaluation by hand: the prior's law best by mean (0.9 mm), the Shape-NODE's
    on the circle; the compensated row 0.7, the lab policy 0.56 mm."""
    prior, shape = PRIOR_FF, SHAPE_FF
    rmse = {  # the prior's law is best by mean (0.9), the Shape-NODE's on the circle
        ("circle", prior): 1.0,
        ("circle", shape): 0.8,
        ("square", prior): 0.8,
        ("square", shape): 1.2,
    }
    ev = study.Evaluation()
    for t in ("circle", "square"):
        for c, v in ((prior, rmse[(t, prior)]), (shape, rmse[(t, shape)])):
            ev.cells[(c, t)] = _cell(v, 2.0)
        ev.cells[(study.COMPENSATED, t)] = _cell(0.7, 2.0)
        ev.cells[("Control-NODE (lab)", t)] = _cell(0.56, 2.5)
        ev.cells[("Control-NODE", t)] = _cell(1.5, 4.0)
        ev.cells[(study.OPEN_LOOP, t)] = _cell(3.0, 9.0)
    return ev


def _with_residual(ev: study.Evaluation) -> study.Evaluation:
    """``ev`` plus the residual policy (0.40 / 0.52 mm, the square's max error 3.5 mm) and its law
    (0.50 mm on both)."""
    from tdcr_lib.experiments.control_study import BACKLASH_INVERSE, RESIDUAL

    both = study.Evaluation(dict(ev.cells))
    for t, (r, b) in {"circle": (0.40, 0.50), "square": (0.52, 0.50)}.items():
        both.cells[(RESIDUAL, t)] = _cell(r, 3.5 if t == "square" else 1.0)
        both.cells[(BACKLASH_INVERSE, t)] = _cell(b, 1.0)
    return both


def test_the_best_uncompensated_law_is_picked_per_trajectory_in_both_notebooks():
    """Notebook 03's target table and notebook 05's (camera_study.summaries) name the same law
    per trajectory: the best uncompensated one on that trajectory, not the best by mean."""
    from tdcr_lib.experiments import camera_study

    prior, shape = PRIOR_FF, SHAPE_FF
    ev = _lab_evaluation()
    assert study.best_uncompensated(ev, "circle") == shape and study.best_uncompensated(ev, "square") == prior
    _, rows = camera_study.summaries({"lab": ev}, "twin")
    assert [r[:2] for r in rows] == [["Circle", shape], ["Square", prior]]
    assert rows[0][2] == pytest.approx(0.56 / 0.8) and rows[1][2] == pytest.approx(0.56 / 0.8)
    assert rows[0][3] == pytest.approx(0.8) and rows[0][4] == 2.5
    # each regime's paragraph names the lab policy where the regime ran it (both, since stop 42), else not
    texts, _ = camera_study.summaries({"paper": ev}, "twin")
    assert "lab Control-NODE 0.560 mm" in texts[0] and "Control-NODE 1.500 mm" in texts[0]
    no_lab = study.Evaluation({k: v for k, v in ev.cells.items() if k[0] != "Control-NODE (lab)"})
    assert "lab Control-NODE" not in camera_study.summaries({"paper": no_lab}, "twin")[0][0]
    with pytest.raises(ValueError, match="no uncompensated law"):
        study.best_uncompensated(study.Evaluation({("x", "circle"): _cell(1.0, 1.0)}), "circle")
    # with the residual policy and its law in the lab regime: its own target rows, and who wins
    from tdcr_lib.experiments.control_study import BACKLASH_INVERSE, RESIDUAL

    both = _with_residual(ev)
    texts, lab_rows = camera_study.summaries({"lab": both}, "twin")
    assert lab_rows == rows and len(texts) == 4
    assert "best classical row but the backlash inverse (below)" in texts[0]
    assert "best classical (" in camera_study.summaries({"lab": ev}, "twin")[0][0]
    res_rows = camera_study.target_rows(both, RESIDUAL)
    assert res_rows[0][2] == pytest.approx(0.40 / 0.8) and res_rows[1][3] == pytest.approx(0.52 / 0.7)
    assert "**not met** (5 of 6)" in texts[2]  # the square's 3.5 mm max error
    assert "**the residual beats it by 8 %**" in texts[3] and "0.80-1.04x per trajectory" in texts[3]
    both.cells[(BACKLASH_INVERSE, "circle")] = _cell(0.30, 1.0)
    assert "the residual does not beat its law** (1.15x)" in camera_study.summaries({"lab": both}, "twin")[0][3]
    assert "Against the strongest classical row" not in texts[3]  # no offset-filtered row ran
    # with the strongest classical row, the law reading its frames through the model
    from tdcr_lib.experiments.control_study import OFFSET_INVERSE

    for t, v in {"circle": 0.30, "square": 0.34}.items():
        both.cells[(OFFSET_INVERSE, t)] = _cell(v, 1.0)
    texts = camera_study.summaries({"lab": both}, "twin")[0]
    assert "best classical row but the backlash inverse and its offset filter (below)" in texts[0]
    assert f"({OFFSET_INVERSE}, notebook 03's offset filter): 0.320 mm, 0.80x the law, the strongest" in texts[3]
    assert "**both policies lose to it** (the residual 1.44x, the lab Control-NODE 1.75x)" in texts[3]
    for t in ("circle", "square"):  # weaker than the law (0.40 mm), ahead of both policies: the law stays strongest
        both.cells[(OFFSET_INVERSE, t)] = _cell(0.5, 1.0)
    text = camera_study.summaries({"lab": both}, "twin")[0][3]
    assert "0.500 mm, 1.25x the law: **on this robot it is weaker than the law**, which stays" in text
    assert "(the residual 0.92x it, the lab Control-NODE 1.12x)" in text and "beats it by" not in text


def test_notebook_05_exempts_only_its_wall_clock_target():
    """Notebook 05 stops on every missed target but the lab Control-NODE's own (reported in its
    table) and the loop's step time, whose measurement of record is ``bench --only twin_lab``:
    the exempt prefix matches the loop row and no other row of the table."""
    from tdcr_lib.experiments import camera_study

    ref = np.stack([np.linspace(0, 0.01, 50), np.zeros(50), np.full(50, 0.2)], 1)
    run = SimpleNamespace(targets=ref, tips=(ref + 1e-4)[None])  # 0.1 mm off on every axis
    ev = study.Evaluation()
    for t in ("circle", "square"):
        ev.cells[("Control-NODE", t)] = study.Cell(results=[run], runs=[], decision_ms=0.0)
    slow = {"lab": {"Control-NODE": 30.0, "Jacobian (Shape-NODE)": 140.0}}
    targets = camera_study.study_targets({"lab": ev}, {0.0: 1.0, 20.0: 2.0}, slow)
    assert targets.missed == [
        "helix: 20.0 g RMSE at most 1.5x the 0 g (mm)",
        f"{camera_study.TIMED_TARGET}: the slowest row's step (Jacobian (Shape-NODE)) under 100 ms (ms)",
    ]
    exempt = [m for m in targets.missed if m.startswith(("lab Control-NODE", camera_study.TIMED_TARGET))]
    assert exempt == targets.missed[1:]  # the slow loop is reported, the payload miss still stops the notebook
    assert "140.000" in targets.table() and "**not met**" in targets.table()
    fast = {"lab": {"Control-NODE": 30.0, "Jacobian (Shape-NODE)": 40.0}}
    assert camera_study.study_targets({"lab": ev}, {0.0: 1.0, 20.0: 1.2}, fast).missed == []
    # the residual policy's targets are reported under the same exempt prefix
    from tdcr_lib.experiments.control_study import RESIDUAL

    res_rows = camera_study.target_rows(_with_residual(_lab_evaluation()), RESIDUAL)
    with_res = camera_study.study_targets({"lab": ev}, {0.0: 1.0, 20.0: 1.2}, fast, residual_rows=res_rows)
    assert with_res.missed == ["lab Control-NODE (residual), Square: max error (mm)"]


def test_steps_at_a_bound_are_counted_and_their_errors_split_from_the_rest():
    from tdcr_lib.control.tracking import TrackingResult

    bounds = np.array(SPEC.action_bounds, dtype=float)
    targets = np.zeros((4, 3))
    tips = np.zeros((2, 4, 3))
    tips[0, 1, 0], tips[1, 3, 0] = 0.004, 0.001  # 4 mm at a bound, 1 mm off it
    acts = np.zeros((2, 4, bounds.size))
    acts[0, 1, 7] = -bounds[7]  # one tendon at its (negative) bound
    acts[1, 2, 0] = bounds[0] - 1e-3  # 1 mm inside: not at the bound
    res = TrackingResult(targets=targets, tips=tips, measured=tips, actions=acts, shapes=None)
    cell = study.Cell(results=[res], runs=[{"max_dist": 4.0}], decision_ms=0.0)
    sat = cell.at_bounds(bounds)
    assert sat.shape == (2, 4) and sat.sum() == 1 and sat[0, 1]
    ev = study.Evaluation({("a", "circle"): cell})
    md = study.saturation_table(ev, ["a"], bounds)
    assert "| Circle | a | 12.5 | 4.00 | 1.00 |" in md
    with pytest.raises(ValueError, match="bounds must be 9"):
        cell.at_bounds(bounds[:3])
    with pytest.raises(ValueError, match="positive finite"):
        cell.at_bounds(np.full(9, np.nan))


def test_a_range_of_ratios_prints_once_where_both_ends_print_alike():
    from tdcr_lib.report import value_range

    assert value_range([1.41, 1.98, 1.6]) == "1.41-1.98"
    assert value_range([1.741]) == "1.74" and value_range([1.7401, 1.7399]) == "1.74"
    with pytest.raises(ValueError, match="at least one"):
        value_range([])
