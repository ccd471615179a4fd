"""The comparison study's scoring: point RMSE, the evaluation sets, seed summaries and tables."""

import numpy as np
import pytest
import torch

from tdcr_lib import RobotSpec, load_dataset
from tdcr_lib import comparison as cmp
from tdcr_lib import trajectories as tr
from tdcr_lib.learning.data import DatasetError, make_dataset


def test_point_rmse_by_hand():
    truth = torch.zeros(2, 3, 3)
    pred = truth.clone()
    pred[0, 1:, 0] = 3e-3  # 3 mm on both non-base points of sample 0
    pred[1, 2, 1] = 4e-3  # 4 mm on the tip of sample 1
    pred[:, 0] = 1.0  # the base is never scored
    assert cmp.point_rmse(pred, truth) == pytest.approx(np.sqrt((9 + 9 + 0 + 16) / 4))


def test_evaluation_sets_are_seeded_and_repaired(tmp_path, monkeypatch):
    monkeypatch.setattr(cmp, "region_radius_limit", lambda: 0.6)  # the study dataset is not needed here
    sets = cmp.evaluation_sets(folder=tmp_path, n_region=20, n_payload=8, segments=(3,))
    assert set(sets) == {"region_3seg", "payload_0g_3seg", "payload_10g_3seg", "payload_20g_3seg"}
    assert sets["region_3seg"].metadata["radius_limit"] == 0.6
    assert np.array_equal(sets["payload_0g_3seg"].actions, sets["payload_20g_3seg"].actions)  # same actions
    sag = sets["payload_20g_3seg"].tip[:, 2] - sets["payload_0g_3seg"].tip[:, 2]
    assert np.all(sag < 0)  # the payload pulls every tip down
    path = tmp_path / "comparison_payload_10g_3seg.npz"
    path.write_bytes(path.read_bytes()[:200])  # damaged: made again from its seed
    again = cmp.evaluation_sets(folder=tmp_path, n_region=20, n_payload=8, segments=(3,))
    assert np.array_equal(again["payload_10g_3seg"].points, sets["payload_10g_3seg"].points)
    assert load_dataset(path).metadata["seed"] == cmp.PAYLOAD_SEED


def test_radius_limit_must_agree():
    ds = make_dataset(RobotSpec.paper(3), 4, seed=0, progress=False)
    model = torch.nn.Linear(1, 1)
    model.checkpoint_metadata = {"dataset": {"radius_limit": 0.5}}
    ds.metadata["radius_limit"] = 0.5
    assert cmp._radius_limit(model, ds) == 0.5
    ds.metadata["radius_limit"] = 0.6
    with pytest.raises(ValueError, match="trained to radius 0.5, the region set says 0.6"):
        cmp._radius_limit(model, ds)
    model.checkpoint_metadata = {}
    del ds.metadata["radius_limit"]
    with pytest.raises(DatasetError, match="radius limit"):
        cmp._radius_limit(model, ds)


def _rows():
    rows = []
    for seed, (a, b) in enumerate(((1.0, 2.0), (3.0, 2.0))):
        rows += [
            {"model": "node", "segments": 3, "seed": seed, "setting": "test", "rmse_mm": a},
            {"model": "mlp", "segments": 3, "seed": seed, "setting": "test", "rmse_mm": b},
        ]
    return rows


def test_summaries_and_tables():
    s = cmp.summarise(_rows())
    assert s[("node", 3, "test")] == (2.0, 1.0, 2) and s[("mlp", 3, "test")] == (2.0, 0.0, 2)
    id_table, _ = cmp.shape_tables(
        _rows()
        + [
            {"model": "mlp", "segments": 3, "seed": 0, "setting": "inner", "rmse_mm": 1.0},
            {"model": "mlp", "segments": 3, "seed": 0, "setting": "outer", "rmse_mm": 3.0},
        ]
    )
    assert "| Shape-NODE | **2.000 ± 1.000** |" in id_table  # a tie goes to the first row
    id_table, _ = cmp.shape_tables(_rows(), {("node", 3): [1.0, 3.0], ("mlp", 3): [2.5]})
    assert "3 seg (10k, 2 seeds)" in id_table  # the 10k column: mean ± std where several seeds are trained
    assert "| Shape-NODE | **2.000 ± 1.000** | 2.000 ± 1.000 |" in id_table and "| 2.500 |" in id_table
    assert cmp.growth(
        _rows() + [{"model": "mlp", "segments": 3, "seed": 0, "setting": "outer", "rmse_mm": 6.0}],
        "mlp",
        3,
        "outer",
        "test",
    ) == (3.0, 0.0, 1)
    extra = [{"model": "mlp", "segments": 3, "seed": 0, "setting": "outer", "rmse_mm": 6.0}]
    assert cmp.growth(_rows() + extra, "mlp", 3, "outer", "test", diff=True) == (4.0, 0.0, 1)
    track = [
        {"seed": s, "controller": c, "trajectory": "square", "rmse_mm": v, "max_error_mm": 2 * v}
        for s, c, v in ((0, "a", 1.0), (1, "a", 2.0), (0, "b", 0.5), (-1, "ref", 0.7))
    ]
    table = cmp.seed_table(track, ["square"], paper={"a": (2.653, 1.737)})
    assert "| a | 1.500 ± 0.500 | 4.00 | 2.653 ± 1.737 |" in table
    assert "| b | **0.500** | 1.00 | — |" in table and "| ref | 0.700 |" in table
    assert np.array_equal(cmp.seed_means(track, "a", ["square"]), [1.0, 2.0])


def test_unseen_trajectories_are_new_and_reachable():
    assert not set(tr.UNSEEN) & set(tr.TRAJECTORIES)
    for f in tr.UNSEEN.values():
        p = f(100)
        assert p.shape == (100, 3) and np.all(np.abs(p[:, :2]) <= 0.05)
        speed = np.linalg.norm(np.diff(np.vstack((p, p[:1])), axis=0), axis=1) / 0.1
        assert speed.max() <= 0.07  # within the lab policy's training speeds at the 10 s period


def test_comparison_study_ordering_and_settings():
    from tdcr_lib.experiments import comparison as cmp
    from tdcr_lib.experiments import comparison_study as cs

    rows = []
    for key in cmp.PAPER_ORDER:  # the paper's ordering, except the RNN beats the plain NODE
        rmse = {"node": 1.0, "plain": 3.0, "rnn": 2.0, "mlp": 4.0, "open_loop": 5.0}[key]
        name = cs.open_loop("node") if key == "open_loop" else cs.closed_loop(key)
        rows += [
            {"seed": s, "controller": name, "trajectory": "square", "rmse_mm": rmse, "max_error_mm": 1.0}
            for s in (0, 1)
        ]
    text = cs.ordering({"lab": rows}, {"lab": "lab, 10 s"})
    assert "neural ODE < RNN: **does not hold** (3.000 vs 2.000 mm)" in text
    assert "RNN < end-to-end: **holds**" in text
    setups = cs.settings(
        lab_period=10.0,
        hard_period=5.0,
        hard_loss=0.3,
        trajectories=("square",),
        unseen=("triangle",),
        paper_trajectories=("circle",),
        n_points=20,
    )
    assert list(setups) == ["lab", "lab_hard", "paper"]
    assert setups["lab_hard"][0].frame_loss == 0.3 and setups["lab"][1]["square"].shape == (100, 3)
    assert set(setups["lab"][1]) == {"square", "triangle"} and setups["paper"][1]["circle"].shape == (20, 3)


def _policy_rows(rmse, seeds=(0,), trajectories=("square", "triangle")):
    """Tracking rows with ``rmse[controller]`` on every trajectory and seed (``-1``: a seedless reference row)."""
    return [
        {"seed": s, "controller": c, "trajectory": t, "rmse_mm": v, "max_error_mm": 2 * v}
        for c, v in rmse.items()
        for s in ((-1,) if c in (STUDY_REFS) else seeds)
        for t in trajectories
    ]


STUDY_REFS = (
    "compensated Jacobian (Shape-NODE)",
    "Control-NODE (lab), shipped",
    "compensated Jacobian + backlash inverse (Shape-NODE)",
    "compensated Jacobian + backlash inverse + offset filter (Shape-NODE)",
)


def test_policy_targets_over_seeds():
    from tdcr_lib.experiments import comparison as cmp
    from tdcr_lib.experiments import comparison_study as cs
    from tdcr_lib.experiments import study

    assert study.COMPENSATED == STUDY_REFS[0] and cs.SHIPPED_LAB == STUDY_REFS[1]
    shape_rows = [
        {"model": m, "segments": k, "seed": 0, "setting": st, "rmse_mm": v * (1 + (st != "test"))}
        for m, v in {"node": 0.1, "plain": 1.0, "mlp": 3.0, "rnn": 2.0}.items()
        for k in (3, 4)
        for st in ("test", "inner", "outer", "payload_0g", "payload_20g")
    ]
    base = {cs.open_loop(m): 5.0 for m in cmp.MODEL_NAMES} | {STUDY_REFS[0]: 0.9, STUDY_REFS[1]: 0.5}
    # lab: the RNN's policy best, the Shape-NODE's worse than the compensated law; hard: the Shape-NODE's best
    lab = _policy_rows(
        base | {cs.closed_loop(m): v for m, v in {"node": 1.0, "plain": 1.2, "mlp": 1.5, "rnn": 0.95}.items()},
        (0, 1, 2),
    )
    hard = _policy_rows(
        base | {cs.closed_loop(m): v for m, v in {"node": 0.5, "plain": 0.6, "mlp": 0.8, "rnn": 0.55}.items()},
        (0, 1, 2),
    )
    targets, closed, best_open, compensated = cs.study_targets(
        shape_rows,
        {"lab": lab, "lab_hard": hard},
        {"lab_hard": "lab, hard", "lab": "lab, 10 s"},
        models=list(cmp.MODEL_NAMES),
        trajectories=["square"],
        unseen=["triangle"],
        bench="/nonexistent.json",
    )
    got = {r[0]: r[3] for r in targets.rows}
    best = "the policy through the Shape-NODE is the best model variant (mean over the trajectories and seeds)"
    assert got[f"lab, 10 s (3 seeds): {best}"] == "**not met**"
    assert got[f"lab, hard (3 seeds): {best}"] == "met"
    comp = "the policy through the Shape-NODE beats the compensated Jacobian"
    assert got[f"lab, 10 s (3 seeds): {comp}"] == "**not met**" and got[f"lab, hard (3 seeds): {comp}"] == "met"
    assert closed["lab"]["rnn"] == pytest.approx(0.95) and closed["lab_hard"]["node"] == pytest.approx(0.5)
    assert best_open["lab"] == 5.0
    assert compensated == {"lab": pytest.approx(0.9), "lab_hard": pytest.approx(0.9)}
    # the same policy twice (the seed-0 row through the Shape-NODE and the shipped reference row)
    gap_rows = [r for r in hard if r["seed"] in (0, -1)]
    for r in gap_rows:
        if r["controller"] == cs.closed_loop("node"):
            r["rmse_mm"] = 0.5 + (0.001 if r["trajectory"] == "square" else 0.0)
    assert "at most 0.0010 mm over 2 cells" in cs.same_policy_gap({"lab_hard": gap_rows})
    with pytest.raises(ValueError, match="no trajectory"):
        cs.same_policy_gap({"lab": [r for r in lab if r["seed"] == 1]})


def test_the_backlash_inverse_row_is_reported_against_the_policies():
    """Where a setting has the backlash inverse (notebook 06's lab settings), the targets gain a
    reported row against it and the text names who wins, with the numbers; a setting without
    it (the paper regime) says nothing about it."""
    from tdcr_lib.experiments import comparison as cmp
    from tdcr_lib.experiments import comparison_study as cs
    from tdcr_lib.experiments.control_study import BACKLASH_INVERSE

    assert BACKLASH_INVERSE == STUDY_REFS[2]
    base = {cs.open_loop(m): 5.0 for m in cmp.MODEL_NAMES} | {STUDY_REFS[0]: 0.9, STUDY_REFS[1]: 0.6}
    policies = {cs.closed_loop(m): v for m, v in {"node": 0.5, "plain": 0.6, "mlp": 0.8, "rnn": 0.55}.items()}
    lab = _policy_rows(base | policies | {BACKLASH_INVERSE: 0.25}, (0, 1, 2))
    hard = _policy_rows(base | policies | {BACKLASH_INVERSE: 1.0}, (0, 1, 2))
    paper = _policy_rows(base | policies, (0, 1, 2))
    labels = {"lab_hard": "lab, hard", "lab": "lab, 10 s", "paper": "paper"}
    shape = [
        {"model": m, "segments": k, "seed": 0, "setting": st, "rmse_mm": 1.0}
        for m in cmp.MODEL_NAMES
        for k in (3, 4)
        for st in ("test", "inner", "outer", "payload_0g", "payload_20g")
    ]
    targets, *_ = cs.study_targets(
        shape,
        {"lab": lab, "lab_hard": hard, "paper": paper},
        labels,
        models=list(cmp.MODEL_NAMES),
        trajectories=["square"],
        unseen=["triangle"],
        bench="/nonexistent.json",
    )
    got = {r[0]: (r[1], r[3]) for r in targets.rows}
    inv = "the policy through the Shape-NODE beats the backlash inverse; reported, not asserted"
    assert got[f"lab, 10 s (3 seeds): {inv}"] == ("0.500 vs 0.250 mm", "**not met**")
    assert got[f"lab, hard (3 seeds): {inv}"] == ("0.500 vs 1.000 mm", "met")
    assert not any("backlash inverse" in k for k in got if k.startswith("paper"))
    text = cs.inverse_text({"lab": lab, "lab_hard": hard, "paper": paper}, labels, ["square"])
    assert "lab, hard: the backlash inverse 1.000 mm" in text and "the better policy beats it by 50 %" in text
    assert "lab, 10 s: the backlash inverse 0.250 mm" in text and "the better one is 2.00x its RMSE" in text
    assert "offset filter" not in text.split(")", 1)[1]  # neither setting ran the offset-filtered row
    assert "paper:" not in text
    assert cs.inverse_text({"paper": paper}, {"paper": "paper"}, ["square"]) == ""
    # with the offset-filtered row: its own reported target, and the verdict against the stronger of the two
    off = STUDY_REFS[3]
    assert cs.OFFSET_INVERSE == off
    lab = _policy_rows(base | policies | {BACKLASH_INVERSE: 0.25, off: 0.2}, (0, 1, 2))
    hard = _policy_rows(base | policies | {BACKLASH_INVERSE: 1.0, off: 1.25}, (0, 1, 2))
    targets, *_ = cs.study_targets(
        shape, {"lab": lab, "lab_hard": hard, "paper": paper}, labels, models=list(cmp.MODEL_NAMES),
        trajectories=["square"], unseen=["triangle"], bench="/nonexistent.json",
    )  # fmt: skip
    got = {r[0]: (r[1], r[3]) for r in targets.rows}
    strong = (
        "the policy through the Shape-NODE beats the backlash inverse with the offset filter; reported, not asserted"
    )
    assert got[f"lab, 10 s (3 seeds): {strong}"] == ("0.500 vs 0.200 mm", "**not met**")
    assert got[f"lab, hard (3 seeds): {strong}"] == ("0.500 vs 1.250 mm", "met")
    text = cs.inverse_text({"lab": lab, "lab_hard": hard, "paper": paper}, labels, ["square"])
    assert "lab, 10 s: the backlash inverse 0.250 mm, with the offset filter 0.200" in text
    assert "row (the stronger: the offset filter) **every policy loses to it**: the better one is 2.50x" in text
    assert "row (the stronger: without it) the better policy beats it by 50 %" in text
