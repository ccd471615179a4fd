"""The lab Control-NODE's targets table (``control_study.lab_targets``, notebook 03): each
target read from ``study.LAB_POLICY_TARGETS`` and judged on its own numbers, on synthetic
evaluations whose cells say exactly what each row must show; and notebook 03's claims
(``check_claims``), which stop the notebook at the first that fails."""

import numpy as np
import pytest

from tdcr_lib.experiments import study
from tdcr_lib.experiments.control_study import LAB, lab_targets
from tdcr_lib.experiments.study import Cell, Evaluation


class _Cell(Cell):
    """A cell whose mean RMSE over axes is ``rmse`` and whose max error is ``max_error`` (mm),
    with given pooled errors (the paper-regime claims read them)."""

    def __init__(self, rmse: float, max_error: float, pooled: dict | None = None):
        runs = [{"rmse_x": rmse, "rmse_y": rmse, "rmse_z": rmse, "max_dist": max_error}]
        super().__init__(results=[], runs=runs, decision_ms=0.1)
        self._pooled = pooled

    @property
    def pooled(self) -> dict:
        return self._pooled


def _evaluation(table: dict[str, dict[str, tuple[float, float]]]) -> Evaluation:
    return Evaluation({(c, t): _Cell(*v) for c, row in table.items() for t, v in row.items()})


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


def test_lab_targets_report_the_residual_policy_in_the_paper_regime_apart():
    """The residual lab policy, where notebook 03's paper table runs it, gets its own rows, labelled
    reported; the issue's "better of the two shipped policies" still picks between the other two."""
    from tdcr_lib.experiments.control_study import RESIDUAL

    trajs = ("circle",)
    lab = {LAB: (0.6, 2.9), study.COMPENSATED: (0.5, 2.0)} | {c: (1.0, 5.0) for c in study.UNCOMPENSATED}
    ev_lab = _evaluation({c: {t: v for t in trajs} for c, v in lab.items()})
    paper_rows = {"Control-NODE": (0.4, 1.5), LAB: (5.0, 40.0), RESIDUAL: (0.21, 1.2), study.OPEN_LOOP: (0.02, 0.1)}
    paper_rows |= {c: (0.2, 0.8) for c in study.UNCOMPENSATED + (study.COMPENSATED,)}
    ev_paper = _evaluation({c: {t: v for t in trajs} for c, v in paper_rows.items()})
    targets = lab_targets(
        ev_lab,
        ev_paper,
        {5.0: _evaluation({LAB: {"circle": (1.0, 4.0)}})},
        {LAB: 1.0},
        {"metrics": {"seconds_total": 60}},
        study.TRAJECTORY_NAMES,
    )
    got = {r[0]: (r[1], r[3]) for r in targets.rows}
    label = "paper regime, reported: the residual lab policy"
    assert got[f"{label} / best feedback baseline (Jacobian (prior))"] == ("1.050", "met")
    assert got[f"{label} / open loop (Shape-NODE)"] == ("10.500", "**not met**")
    assert got[f"{label}: max error"] == ("1.200 mm", "met")
    assert "paper regime: better policy (Control-NODE) / best feedback baseline (Jacobian (prior))" in got


def test_tracking_targets_count_each_number_once_and_read_the_reference_rows():
    """The one count behind notebook 05's target tables, the selection set's rows and the
    residual policy's paragraph: per trajectory the ratios to the best uncompensated law (picked
    on the reference evaluation) and to the compensated Jacobian, and the max error."""
    lab = {
        LAB: {"circle": (0.6, 2.9), "square": (0.8, 3.2)},
        study.COMPENSATED: {"circle": (0.5, 2.0), "square": (0.9, 3.0)},
        **{c: {"circle": (1.0 + i, 5.0), "square": (1.0 + i, 5.0)} for i, c in enumerate(study.UNCOMPENSATED)},
    }
    tt = study.tracking_targets(_evaluation(lab), LAB)
    assert tt.trajectories == ("circle", "square") and tt.laws == (study.UNCOMPENSATED[0],) * 2
    assert tt.to_uncompensated == pytest.approx((0.6, 0.8)) and tt.to_compensated == pytest.approx((1.2, 0.8 / 0.9))
    assert tt.max_error == (2.9, 3.2)
    assert tt.checks == [True, False, False, True, True, False] and (tt.met, tt.total) == (3, 6)
    # another evaluation of the same runs holds the policy; the compared rows come from the reference,
    # whose best uncompensated law on the square is the second one
    ref = {k: dict(v) for k, v in lab.items() if k != LAB}
    ref[study.UNCOMPENSATED[1]]["square"] = (0.4, 5.0)
    other = _evaluation({LAB: {"circle": (0.3, 1.0), "square": (0.3, 1.0)}})
    tt = study.tracking_targets(other, LAB, reference=_evaluation(ref))
    assert tt.laws == (study.UNCOMPENSATED[0], study.UNCOMPENSATED[1])
    assert tt.to_uncompensated == pytest.approx((0.3, 0.75)) and tt.met == 5


def _claims_inputs():
    """check_claims' arguments for a lab regime in which every claim of notebook 03 holds."""
    from tdcr_lib.control.control_lab import ABLATIONS

    trajs = ("circle", "square")
    pooled = {f"{k}_{a}": 0.5 for k in ("rmse", "std") for a in "xyz"}  # below every paper cell
    paper = {(c, t): _Cell(0.2, 0.8) for c in study.CLASSICAL for t in trajs}
    paper |= {("Control-NODE", t): _Cell(0.5, 2.0, pooled) for t in trajs}
    lab = {(study.COMPENSATED, t): _Cell(0.6, 3.0) for t in trajs} | {(LAB, t): _Cell(0.5, 2.9) for t in trajs}
    lab |= {(study.OPEN_LOOP, t): _Cell(3.0, 9.0) for t in trajs}
    lab |= {(c, t): _Cell(0.8 + 0.1 * i, 4.0) for i, c in enumerate(study.UNCOMPENSATED) for t in trajs}
    ev_lab = Evaluation(lab)
    full = ["shipped lab Control-NODE (the full recipe, 3000 it.)", 0.6, 4.0, 1.0, 5.0, 0.5, 0.55, 1.1]
    rows = [full] + [[name] + [v + 0.1 for v in full[1:]] for name in ABLATIONS]
    return dict(
        ev_paper=Evaluation(paper),
        ev_lab=ev_lab,
        best_classical=study.COMPENSATED,
        best_uncomp=study.UNCOMPENSATED[0],
        drop_ratio=1.5,
        ablation={
            "all (lab)": Evaluation({(study.COMPENSATED, t): _Cell(0.6, 3.0) for t in trajs}),
            "none (10 Hz, noise only)": Evaluation({(study.COMPENSATED, t): _Cell(0.4, 2.0) for t in trajs}),
        },
        recipe_rows=rows,
        ablations_of_rows=list(ABLATIONS),
        sweep={5.0: Evaluation({(LAB, t): _Cell(1.0, 4.9) for t in trajs}), 10.0: ev_lab},
        pay_ratio={LAB: 1.1},
    )


def test_notebook_03_claims_hold_and_name_the_first_that_fails():
    from tdcr_lib.control.control_lab import ABLATIONS
    from tdcr_lib.experiments.control_study import check_claims

    kw = _claims_inputs()
    checked = check_claims(kw.pop("ev_paper"), kw.pop("ev_lab"), **kw)
    assert "lab 5 s: lab Control-NODE max error 4.90 mm <= 5 mm" in checked
    assert "payload helix: lab Control-NODE 20 g / 0 g 1.10 <= 1.25" in checked
    assert "lab: lab Control-NODE 0.500 mm <= 0.7 x Jacobian (prior) 0.800 mm" in checked
    assert "lab square: lab Control-NODE max error 2.90 mm <= 3 mm" in checked
    assert "lab circle: lab Control-NODE max error 2.90 mm <= 3 mm" in checked
    # paper cells, best classical, open loop x2, spread, dropout, effects, compensated x2,
    # uncompensated, max error x2 (circle, square), 5 s, payload, the recipe's rows
    assert len(checked) == 2 * 6 + 1 + 2 + 1 + 1 + 1 + 2 + 1 + 2 + 1 + 1 + len(ABLATIONS)
    kw = _claims_inputs()
    kw["ev_lab"].cells[(LAB, "circle")] = _Cell(0.5, 3.1)  # the circle over 3 mm now fails
    with pytest.raises(AssertionError, match="lab circle: lab Control-NODE max error 3.10 mm <= 3 mm"):
        check_claims(kw.pop("ev_paper"), kw.pop("ev_lab"), **kw)
    kw = _claims_inputs()
    kw["sweep"][5.0] = Evaluation({(LAB, "circle"): _Cell(1.0, 5.2)})
    with pytest.raises(AssertionError, match="lab 5 s: lab Control-NODE max error 5.20 mm <= 5 mm"):
        check_claims(kw.pop("ev_paper"), kw.pop("ev_lab"), **kw)
    kw = _claims_inputs()
    kw["recipe_rows"][1][1] = 0.5  # an ingredient whose removal helps the 10 s tracking
    with pytest.raises(AssertionError, match=r"recipe \(10 s\): no_preview 0.500 > the shipped policy 0.600"):
        check_claims(kw.pop("ev_paper"), kw.pop("ev_lab"), **kw)


def test_recipe_ablation_refuses_a_row_trained_at_another_budget(monkeypatch):
    """A row trained at another budget than the shipped policy would measure the budget as well as
    its ingredient: the ablation table refuses it and names the row, both budgets and the fix."""
    from types import SimpleNamespace

    import tdcr_lib.pretrained as pretrained
    from tdcr_lib.experiments import control_study as cst

    def fake(kind, n_segments, variant):
        return SimpleNamespace(checkpoint_metadata={"train_config": {"iterations": 400}})

    monkeypatch.setattr(pretrained, "load_pretrained", fake)
    shipped = SimpleNamespace(checkpoint_metadata={"train_config": {"iterations": 3000}})
    S = SimpleNamespace(spec=SimpleNamespace(n_segments=3))
    with pytest.raises(ValueError, match=r"'no_preview' was trained 400 iterations, the shipped lab policy 3000"):
        cst.recipe_ablation(
            S, None, {"no_preview": ""}, {}, shipped, 10.0, sweep={}, pay_evs={}, n_payload_runs=1, payload_seed=0
        )


def test_budget_text_says_who_wins_without_the_backlash():
    from tdcr_lib.experiments.control_study import budget_text

    rows = {
        "all (lab)": {LAB: (0.47, 3.0), study.COMPENSATED: (0.58, 4.0)},
        "without backlash": {LAB: (0.41, 2.1), study.COMPENSATED: (0.35, 1.5)},
        "without backlash + noise": {LAB: (0.28, 1.8), study.COMPENSATED: (0.13, 0.8)},
    }
    budget = {k: _evaluation({c: {"circle": v} for c, v in row.items()}) for k, row in rows.items()}
    text = budget_text(budget, LAB, study.COMPENSATED)
    assert "0.470 mm against" in text and "(0.81x)" in text and "0.410 against 0.350 (1.17x)" in text
    assert "(2.15x)" in text and "compensated law is the better controller" in text
    budget["without backlash"] = _evaluation({LAB: {"circle": (0.30, 2.0)}, study.COMPENSATED: {"circle": (0.35, 1.5)}})
    assert "stays ahead without the backlash" in budget_text(budget, LAB, study.COMPENSATED)


def test_effect_budget_runs_every_variant_and_reattaches_the_policy(tmp_path):
    import numpy as np

    from tdcr_lib import Regime, RobotSpec, load_pretrained
    from tdcr_lib.experiments import control_study as cst

    spec, lab = RobotSpec.paper(3), Regime.lab()
    shape_node = load_pretrained("shape_node", n_segments=3)
    policy = load_pretrained("control_node", n_segments=3, variant="lab")
    engine = shape_node.inference_engine()
    policy.attach(engine, lab)
    S = cst.Setup(spec, shape_node, gains=(1.0,), n_runs=1, n_tune_runs=1, seed=0, folder=tmp_path)
    refs = {"circle": study.trajectories_at(10.0, lab.dt)["circle"][:3]}
    with pytest.raises(ValueError, match="attach every policy"):
        cst.effect_budget(
            S, lab, {"bare": load_pretrained("control_node", n_segments=3, variant="lab")}, [], {}, refs, 10
        )
    seen = []
    real = study.evaluate

    def spy(rows, *a, **k):  # the latency each variant's policy was attached with
        seen.append(rows[LAB].latency)
        return real(rows, *a, **k)

    cst.study.evaluate = spy
    try:
        budget, md = cst.effect_budget(S, lab, {LAB: policy}, [study.COMPENSATED], {study.COMPENSATED: 1.0}, refs, 10)
    finally:
        cst.study.evaluate = real
    labels = ["all (lab)"] + ["without " + " + ".join(e.replace("_", " ") for e in x) for x in cst.LEFT_OUT]
    assert list(budget) == labels and seen == [1, 1, 0, 1, 1, 1, 1, 1]
    assert policy.latency == lab.latency and policy.shape_model is engine
    for label, ev in budget.items():
        row = next(line for line in md.splitlines() if line.startswith(f"| {label} |"))
        assert f"{ev.summary(LAB)[0]:.3f} / {ev.summary(LAB)[1]:.2f}" in row
        assert np.isfinite(ev.summary(study.COMPENSATED)[0])
    assert (tmp_path / "table_lab_effects.md").read_text().count("\n| ") == len(labels) + 1


def test_backlash_text_says_plainly_when_the_lab_policy_loses_to_the_backlash_inverse():
    from tdcr_lib.experiments.control_study import BACKLASH_INVERSE, backlash_text

    ten = {LAB: (0.47, 3.1), study.COMPENSATED: (0.58, 4.0), BACKLASH_INVERSE: (0.235, 1.0)}
    fast = {LAB: (0.67, 3.3), study.COMPENSATED: (0.85, 5.5), BACKLASH_INVERSE: (0.28, 1.6)}
    found = {
        "ident": {"band": 0.000196},
        "ten": _evaluation({c: {"circle": v, "square": (v[0] / 2, v[1])} for c, v in ten.items()}),
        "fast": _evaluation({c: {"circle": v} for c, v in fast.items()}),
    }
    text = backlash_text(found, LAB)
    assert "band of 0.196 mm" in text and "from 0.435 to 0.176 mm" in text and "max 4.00 -> 1.00 mm" in text
    assert "2.00x the backlash inverse on the mean, 2.00x per trajectory" in text
    assert "at 5 s 0.670 against 0.280 mm (max 3.30 against 1.60)" in text
    assert "the lab policy loses to it" in text
    found["ten"] = _evaluation({c: {"circle": (0.2 if c == LAB else 0.3, 1.0)} for c in ten})
    assert "stays ahead of the backlash inverse" in backlash_text(found, LAB)


def test_backlash_baseline_identifies_the_band_tunes_both_laws_and_writes_its_table(tmp_path):
    from tdcr_lib import Regime, RobotSpec, load_pretrained
    from tdcr_lib import trajectories as tr
    from tdcr_lib.experiments import control_study as cst

    spec, lab = RobotSpec.paper(3), Regime.lab()
    shape_node = load_pretrained("shape_node", n_segments=3)
    policy = load_pretrained("control_node", n_segments=3, variant="lab").attach(shape_node.inference_engine(), lab)
    S = cst.Setup(spec, shape_node, gains=(0.5, 1.0), n_runs=1, n_tune_runs=1, seed=0, folder=tmp_path)
    refs = {"circle": study.trajectories_at(10.0, lab.dt)["circle"][:20]}
    fast = {"circle": study.trajectories_at(5.0, lab.dt)["circle"][:10]}
    found, md = cst.backlash_baseline(S, lab, {LAB: policy}, refs, fast, tr.helix(20), 0.15)
    assert found["ident"]["band"] == pytest.approx(lab.backlash, abs=2e-5)
    assert set(found["gains"]) == {study.COMPENSATED, cst.BACKLASH_INVERSE} and set(found["gains"].values()) <= {
        0.5,
        1.0,
    }
    for c in (LAB, study.COMPENSATED, cst.BACKLASH_INVERSE):
        row = next(line for line in md.splitlines() if line.startswith(f"| {c}"))
        assert f"{found['ten'].summary(c)[0]:.3f} / {found['ten'].summary(c)[1]:.2f}" in row
        assert f"{found['fast'].summary(c)[0]:.3f} / {found['fast'].summary(c)[1]:.2f}" in row
    written = (tmp_path / "table_lab_backlash.md").read_text()
    assert "0.196 mm, reversal test" in written and "python -m tdcr_lib backlash-baseline" in written
    rob, rob_md = cst.backlash_robustness(
        S, lab, {LAB: policy}, found, refs, 0.15, period=2.0, n_payload_runs=1, payload_seed=200
    )
    assert set(rob["payload"]) == {0, 20} and sorted(rob["bands"]) == [0.5, 1.0, 1.5]
    assert rob["bands"][1.0] is found["ten"]  # the identified band's row is the table's own runs
    for c in (LAB, study.COMPENSATED, cst.BACKLASH_INVERSE):
        light, heavy = (rob["payload"][g].cell(c, "helix").mean_rmse for g in (0, 20))
        assert f"| {c} | {light:.3f} | {heavy:.3f} | {heavy / light:.2f} |" in rob_md
    band = found["ident"]["band"]
    assert f"| 1.5 x ({band * 1.5e3:.3f} mm) | {rob['bands'][1.5].summary(cst.BACKLASH_INVERSE)[0]:.3f} |" in rob_md
    assert "--robustness" in (tmp_path / "table_lab_backlash_robustness.md").read_text()


def test_residual_text_says_who_wins_from_its_numbers():
    from tdcr_lib.experiments.control_study import BACKLASH_INVERSE, RESIDUAL, residual_text

    ten = {LAB: (0.47, 3.1), BACKLASH_INVERSE: (0.2, 0.9), RESIDUAL: (0.16, 0.8)}
    found = {
        "gain": 0.3,
        "ten": _evaluation({c: {"circle": v, "square": (v[0] / 2, v[1])} for c, v in ten.items()}),
        "fast": _evaluation({c: {"circle": (2 * v[0], v[1])} for c, v in ten.items()}),
        "payload": {
            0: _evaluation({c: {"helix": (0.2, 1.0)} for c in ten}),
            20: _evaluation({c: {"helix": (0.2 * k, 1.0)} for c, k in zip(ten, (1.0, 3.0, 1.5))}),
        },
    }
    text = residual_text(found)
    assert "tracks at 0.120 mm mean RMSE (max 0.80), its law alone (K = 0.3) at 0.150 (max 0.90)" in text
    assert "0.80x the law on the mean, 0.80x per trajectory" in text and "0.34x Control-NODE (lab)" in text
    assert "the residual's helix RMSE is 1.50x its 0 g one, the law's 3.00x, Control-NODE (lab)'s 1.00x" in text
    assert "beats the strongest classical row at 10 s by 20 %" in text
    # the rows from the 10 s table of the same runs: per trajectory, against the targets
    lab_rows = {c: {"circle": (0.4 + i, 5.0), "square": (0.1 + i, 5.0)} for i, c in enumerate(study.UNCOMPENSATED)}
    lab_rows[study.COMPENSATED] = {"circle": (0.2, 4.0), "square": (0.1, 4.0)}
    text = residual_text(found, LAB, _evaluation(lab_rows))
    assert "best uncompensated law 0.40 / 0.80 (<= 0.7)" in text  # 0.16 / 0.4, 0.08 / 0.1
    assert "compensated Jacobian 0.80 / 0.80 (<= 1.0), max error 0.8 / 0.8 mm (<= 3): 5 of 6 met" in text
    found["ten"] = _evaluation({c: {"circle": (0.3 if c == RESIDUAL else 0.2, 1.0)} for c in ten})
    assert "does not beat its law at 10 s (0.300 against 0.200 mm)" in residual_text(found)


def test_residual_text_weighs_the_residual_against_the_offset_filtered_law_when_it_ran():
    from tdcr_lib.experiments.control_study import BACKLASH_INVERSE, OFFSET_INVERSE, RESIDUAL, residual_text

    def found_with(ten, heavy):
        return {
            "gain": 0.3,
            "offset_gain": 0.7,
            "ten": _evaluation({c: {"circle": v} for c, v in ten.items()}),
            "fast": _evaluation({c: {"circle": (2 * v[0], v[1])} for c, v in ten.items()}),
            "payload": {
                0: _evaluation({c: {"helix": (0.2, 1.0)} for c in ten}),
                20: _evaluation({c: {"helix": (h, 1.0)} for c, h in zip(ten, heavy)}),
            },
        }

    # the residual beats its law but loses to the offset filter
    ten = {LAB: (0.47, 3.1), BACKLASH_INVERSE: (0.2, 0.9), OFFSET_INVERSE: (0.15, 0.8), RESIDUAL: (0.18, 0.8)}
    text = residual_text(found_with(ten, (0.2, 0.6, 0.5, 0.3)))
    assert "offset filter, K = 0.7) tracks at 0.150 mm (max 0.80) at 10 s, 0.75x the law, and at 0.300" in text
    assert "its helix RMSE is 2.50x its 0 g one, 0.500 against the residual's 0.300 mm" in text
    assert "The residual beats its law at 10 s by 10 %, **and it loses to the strongest classical row" in text
    assert f"({OFFSET_INVERSE}): 1.20x its RMSE at 10 s (0.180 against 0.150 mm).**" in text
    # the residual ahead of both: the verdict names the offset-filtered row as the strongest
    ten[RESIDUAL] = (0.12, 0.7)
    text = residual_text(found_with(ten, (0.2, 0.6, 0.5, 0.3)))
    assert f"beats the strongest classical row ({OFFSET_INVERSE}) at 10 s by 20 %" in text
    # the offset filter worse than the law: the law stays the strongest row
    ten[OFFSET_INVERSE], ten[RESIDUAL] = (0.25, 0.8), (0.22, 0.8)
    assert "does not beat its law at 10 s (0.220 against 0.200 mm)" in residual_text(found_with(ten, (0.2,) * 4))


def _small_residual_study(tmp_path, **kw):
    """residual_study on an untrained small residual policy, one short run a cell: ``(residual, lab, found, md)``."""
    from tdcr_lib import Regime, RobotSpec, load_pretrained
    from tdcr_lib import trajectories as tr
    from tdcr_lib.control.control_lab import lab_policy_config
    from tdcr_lib.control.control_node import ControlNODE
    from tdcr_lib.experiments import control_study as cst

    spec, lab = RobotSpec.paper(3), Regime.lab()
    shape_node = load_pretrained("shape_node", n_segments=3)
    residual = ControlNODE(spec, lab_policy_config(hidden=(16, 16), base_law="backlash_inverse", rate=0.05))
    S = cst.Setup(spec, shape_node, gains=(0.5, 1.0), n_runs=1, n_tune_runs=1, seed=0, folder=tmp_path)
    refs = {"circle": study.trajectories_at(10.0, lab.dt)["circle"][:20]}
    fast = {"circle": study.trajectories_at(5.0, lab.dt)["circle"][:10]}
    found, md = cst.residual_study(
        S, lab, {}, residual, refs, fast, tr.helix(20), 0.15, gains=(0.3,), period=2.0, n_payload_runs=1, **kw
    )
    return residual, lab, found, md


def test_residual_study_attaches_the_identified_band_and_an_untrained_residual_ties_its_law(tmp_path):
    from tdcr_lib.experiments import control_study as cst

    residual, lab, found, md = _small_residual_study(tmp_path)
    assert residual.law.backlash == found["ident"]["band"] == pytest.approx(lab.backlash, abs=2e-5)
    assert found["gain"] == 0.3 and found["offset_gain"] == 0.3
    assert found["rows"] == [cst.BACKLASH_INVERSE, cst.OFFSET_INVERSE, cst.RESIDUAL]
    # the strongest classical row is the same law reading its frames through the model: other runs than the law's
    law, off = (found["ten"].cell(c, "circle").mean_rmse for c in (cst.BACKLASH_INVERSE, cst.OFFSET_INVERSE))
    assert off != law and np.isfinite(off)
    assert f"| {cst.OFFSET_INVERSE}, K = 0.3 |" in md
    for ev in (found["ten"], found["fast"], found["payload"][20]):  # zero residual: the same runs as its law
        t = ev.trajectories[0]
        assert ev.cell(cst.RESIDUAL, t).mean_rmse == pytest.approx(ev.cell(cst.BACKLASH_INVERSE, t).mean_rmse, abs=1e-6)
    row = next(line for line in md.splitlines() if line.startswith(f"| {cst.RESIDUAL}"))
    assert f"{found['ten'].summary(cst.RESIDUAL)[0]:.3f} / {found['ten'].summary(cst.RESIDUAL)[1]:.2f}" in row
    assert "python -m tdcr_lib residual-policy" in (tmp_path / "table_lab_residual.md").read_text()


def test_residual_study_runs_the_residuals_law_on_a_given_fitted_jacobian_and_the_laws_row_on_central_differences(
    tmp_path,
):
    from tdcr_lib import load_pretrained
    from tdcr_lib.experiments import control_study as cst

    net = load_pretrained("jacobian_net", n_segments=3)
    residual, _, found, _ = _small_residual_study(tmp_path, jacobian_net=net)
    assert residual.law.jacobian_net is net
    assert (
        "the residual's law on the fitted Jacobian (JacobianNet), the laws' rows on central differences"
        in (tmp_path / "table_lab_residual.md").read_text()
    )
    # the untrained residual is its law on the fitted Jacobian: close to the law's row on central differences
    # (the shipped fit moves the law's selection-set mean by under 1 %), yet not the same runs
    a, b = (found["ten"].cell(c, "circle").mean_rmse for c in (cst.RESIDUAL, cst.BACKLASH_INVERSE))
    assert a != b and a == pytest.approx(b, rel=0.1)


def test_attach_policy_gives_a_residuals_law_the_fitted_jacobian_and_a_policy_without_a_law_refuses_it():
    from tdcr_lib import Regime, RobotSpec, load_pretrained
    from tdcr_lib.control.control_lab import lab_policy_config
    from tdcr_lib.control.control_node import ControlNODE

    spec, lab = RobotSpec.paper(3), Regime.lab()
    engine = load_pretrained("shape_node", n_segments=3).inference_engine()
    net = load_pretrained("jacobian_net", n_segments=3)
    residual = ControlNODE(spec, lab_policy_config(hidden=(16, 16), base_law="backlash_inverse", rate=0.05))
    study.attach_policy(residual, engine, lab, servo_tau=0.15, backlash=2e-4, jacobian_net=net)
    assert residual.law.jacobian_net is net and residual.law.backlash == 2e-4
    study.attach_policy(residual, engine, lab, servo_tau=0.15, backlash=2e-4)
    assert residual.law.jacobian_net is None
    plain = ControlNODE(spec, lab_policy_config(hidden=(16, 16)))
    with pytest.raises(ValueError, match="jacobian_net is for a policy with a base law"):
        study.attach_policy(plain, engine, lab, servo_tau=0.15, jacobian_net=net)
