"""The lab Control-NODE's targets table (``control_study.lab_targets``, notebook 03): each
target read from ``study.LAB_POLICY_TARGETS`` and judged on its own numbers, on synthetic
evaluations whose cells say exactly what each row must show."""

from tdcr_lib.experiments import study
from tdcr_lib.experiments.control_study import LAB, lab_targets
from tdcr_lib.experiments.study import Cell, Evaluation


def _cell(rmse: float, max_error: float) -> Cell:
    """A cell whose mean RMSE over axes is ``rmse`` and whose max error is ``max_error`` (mm)."""
    return Cell(
        results=[], runs=[{"rmse_x": rmse, "rmse_y": rmse, "rmse_z": rmse, "max_dist": max_error}], decision_ms=0.1
    )


def _evaluation(table: dict[str, dict[str, tuple[float, float]]]) -> Evaluation:
    return Evaluation({(c, t): _cell(*v) for c, row in table.items() for t, v in row.items()})


def test_lab_targets_judge_each_number_against_its_limit():
    lim = study.LAB_POLICY_TARGETS
    trajs = ("circle", "square")
    # circle: 0.6 / best uncompensated 1.0 (met), / compensated 0.5 (not met), max 2.9 (met);
    # square: 0.8 / 1.0 (not met), / 0.9 (met), max 3.2 (not met)
    lab = {
        LAB: {"circle": (0.6, 2.9), "square": (0.8, 3.2)},
        study.COMPENSATED: {"circle": (0.5, 2.0), "square": (0.9, 3.0)},
        **{c: {"circle": (1.0 + i, 5.0), "square": (1.0 + i, 5.0)} for i, c in enumerate(study.UNCOMPENSATED)},
    }
    ev_lab = _evaluation(lab)
    fast = _evaluation({LAB: {t: (1.0, 4.9) for t in trajs}})
    paper_rows = {"Control-NODE": (0.4, 1.5), LAB: (5.0, 40.0), study.OPEN_LOOP: (0.02, 0.1)}
    paper_rows |= {c: (0.2, 0.8) for c in study.UNCOMPENSATED + (study.COMPENSATED,)}
    ev_paper = _evaluation({c: {t: v for t in trajs} for c, v in paper_rows.items()})
    targets = lab_targets(
        ev_lab,
        ev_paper,
        {5.0: fast, 10.0: ev_lab},
        {LAB: 1.3},
        {"metrics": {"seconds_total": 30 * 60}},
        study.TRAJECTORY_NAMES,
    )
    got = {r[0]: (r[1], r[2], r[3]) for r in targets.rows}
    assert got["lab 10 s, Circle: RMSE / best uncompensated (Jacobian (prior))"] == ("0.600", "<= 0.700", "met")
    assert got["lab 10 s, Circle: RMSE / compensated Jacobian"] == ("1.200", "<= 1.000", "**not met**")
    assert got["lab 10 s, Circle: max error"] == ("2.900 mm", "<= 3.000 mm", "met")
    assert got["lab 10 s, Square: RMSE / best uncompensated (Jacobian (prior))"][2] == "**not met**"
    assert got["lab 10 s, Square: RMSE / compensated Jacobian"][2] == "met"
    assert got["lab 10 s, Square: max error"][2] == "**not met**"
    assert got["lab 5 s: max error (circle, square)"] == ("4.900 mm", f"<= {lim['fast_max_error_mm']:.3f} mm", "met")
    # the paper regime: the paper's policy is the better one, 2x the feedback laws and 20x open loop
    better = "paper regime: better policy (Control-NODE)"
    assert got[f"{better} / best feedback baseline (Jacobian (prior))"] == ("2.000", "<= 1.100", "**not met**")
    assert got[f"{better} / open loop (Shape-NODE), the best baseline"][0] == "20.000"
    assert got["paper regime: Control-NODE max error"] == ("1.500 mm", "<= 2.000 mm", "met")
    assert got["lab payload helix: 20 g RMSE / 0 g RMSE"] == ("1.300", "<= 1.250", "**not met**")
    assert got["lab policy full training (min, recorded)"] == ("30.000 min", "<= 45.000 min", "met")
    assert len(targets.rows) == 3 * len(trajs) + 6 and len(targets.missed) == 6
