"""Notebook 02's experiments as library functions: the checks they return are the ones the
notebook asserts, and the tables carry the paper beside ours."""

import pytest

from tdcr_lib import RobotSpec
from tdcr_lib.experiments import shape_eval as se


def test_untrained_shape_node_is_the_prior_and_masking_agrees():
    table, gaps = se.initial_gap(RobotSpec.paper(2), 4, seed=0)
    assert set(gaps) >= {"lie_euler", "rk4"} and gaps["lie_euler"] < 1e-12 and gaps["rk4"] < 1e-5
    assert table.count("\n") == 2 + len(gaps)
    masked = se.masking_comparison(RobotSpec.paper(2), 4, seed=1)
    assert "masked in s" in masked and "normalised arc length" in masked and "40 sample points" in masked


def _fake(k, name, v):
    keys = ["rmse", "std", "tip_rmse"]
    r = {f"{key}_{ax}": v for key in keys for ax in "xyz"}
    return {**r, "mean_dist": v, "max_dist": 2 * v, "tip_dist": v, "n_shapes": 50}


def test_tables_put_the_paper_beside_ours(tmp_path):
    results = {
        (k, m): _fake(k, m, {"Shape-NODE": 0.1, "prior only": 2.0, "plain NODE": 0.5}[m])
        for k in se.ROBOTS
        for m in se.MODELS
    }
    t1, compare = se.write_shape_tables(results, tmp_path)
    assert "| 3 segments | 0.1000 | 0.1000 | 0.1000 | 0.1000 | 0.1000 | 0.1000 | 1.1010 |" in t1
    assert compare.count("\n") == 2 + 4 * 3
    csv = (tmp_path / "table_shape_prediction.csv").read_text().splitlines()
    assert csv[0].startswith("segments,model,rmse_x_mm") and csv[0].endswith(",n_shapes") and len(csv) == 13
    assert se.prior_ratio(results) == {k: pytest.approx(20.0) for k in se.ROBOTS}
