"""The notebooks' toolkit pieces: tables written as markdown and CSV, the targets table, the
one-line training description, and the recurring figures (drawn from a real evaluation)."""

import math

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from tdcr_lib import Regime, RobotSpec, SimRobot, study  # noqa: E402
from tdcr_lib import trajectories as tr  # noqa: E402
from tdcr_lib.control.controllers import JacobianPolicy  # noqa: E402
from tdcr_lib.experiments import plots  # noqa: E402

SPEC = RobotSpec.paper(3)


@pytest.fixture(scope="module")
def ev():
    refs = {"circle": tr.circle(10), "square": tr.square(10)}
    rows = {"J": JacobianPolicy(SPEC), "J half": JacobianPolicy(SPEC, gain=0.5)}
    make = lambda batch, seed: SimRobot(SPEC, regime=Regime.lab(), batch=batch, seed=seed)  # noqa: E731
    return study.evaluate(rows, refs, make, spec=SPEC, n_runs=2, seed=1, progress=False)


def test_summary_is_the_mean_rmse_and_the_max_error_over_trajectories(ev):
    mean, worst = ev.summary("J half")
    assert mean == pytest.approx(np.mean([ev.cell("J half", t).mean_rmse for t in ("circle", "square")]))
    assert worst == max(ev.cell("J half", t).max_error for t in ("circle", "square"))
    assert ev.max_over_trajectories("J") == ev.summary("J")[1]


def test_save_table_writes_markdown_and_csv(tmp_path):
    md = study.save_table(
        tmp_path / "t", "A title", ["controller", "mean RMSE, 5 s"], [["a, b", 1.5], ["c", 2.0]], notes="- a note"
    )
    text = (tmp_path / "t.md").read_text()
    assert text.startswith("# A title\n\n") and md in text and text.endswith("- a note\n")
    assert "| a, b | 1.500 |" in md
    csv = (tmp_path / "t.csv").read_text().splitlines()
    assert csv == ["controller,mean_rmse_5_s", "a; b,1.500000", "c,2.000000"]
    with pytest.raises(ValueError, match="2 values"):
        study.save_table(tmp_path / "u", "T", ["a", "b"], [[1.0]])


def test_targets_say_not_met_with_the_number():
    t = study.Targets()
    assert t.at_most("ratio", 0.5, 0.7)
    assert not t.at_most("max error", 3.2, 3.0, " mm")
    assert not t.at_most("nan", math.nan, 1.0)
    assert t.check("ordering", "a < b", True)
    assert t.missed == ["max error", "nan"]
    table = t.table("target (x)")
    assert "| max error | 3.200 mm | <= 3.000 mm | **not met** |" in table and table.startswith("| target (x) |")


def test_describe_training_reads_the_checkpoint_metadata():
    meta = {
        "train_config": {"iterations": 3000},
        "metrics": {"seconds_total": 1500.0, "seconds_per_iteration": 0.5, "best_val_tip_error_mm": 0.42},
        "machine": {"cpu": "CPU X", "cores": "2"},
        "git_commit": "abc",
    }
    line = study.describe_training(meta)
    assert line.startswith("3000 iterations, 25.0 min (500 ms/iteration) on CPU X (2 cores), commit abc")
    assert "best val tip error mm 0.420" in line


def test_every_figure_draws_and_saves(ev, tmp_path):
    hist = {"iteration": [1, 2, 3], "loss": [3.0, 2.0, 1.0], "val": [1.0, 0.9, 0.8]}
    figs = [
        plots.training_curves(
            [("shipped", hist), ("rerun", hist)],
            [("loss", "loss", "log", None), ("val", "val (mm)", None, (0, 2))],
            title="t",
            path=tmp_path / "a.png",
        ),
        plots.tracking_panels(ev, "J", study.TRAJECTORY_NAMES, title="t", path=tmp_path / "b.png"),
        plots.error_over_time(ev, ["J", "J half"], "circle", 0.1, title="t", path=tmp_path / "c.png"),
        plots.against_period({"J": [1.0, 2.0, 3.0, 4.0]}, (10.0, 5.0), title="t", path=tmp_path / "d.png"),
        plots.against_payload({"J": [1.0, 1.2]}, (0, 20), title="t", path=tmp_path / "e.png"),
    ]
    from tdcr_lib import Cylinder, Sphere

    ax3 = plt.figure().add_subplot(projection="3d")
    plots.draw_obstacle(ax3, Sphere((0.0, 0.02, 0.1), 0.01))
    plots.draw_obstacle(ax3, Cylinder((0.02, 0.0), 0.005, z_min=0.0, z_max=0.1))
    assert len(ax3.collections) == 2
    with pytest.raises(TypeError, match="Sphere or a Cylinder"):
        plots.draw_obstacle(ax3, (0, 0, 0))
    assert len(figs[1].axes) == 2  # a panel per trajectory
    assert len(figs[2].axes[0].lines) == 2  # a line per controller
    for name in "abcde":
        assert (tmp_path / f"{name}.png").stat().st_size > 5000
    plt.close("all")
    with pytest.raises(KeyError, match="no 'val_tip'"):
        plots.training_curves([("s", hist)], [("val_tip", "y", None, None)], title="t")
    with pytest.raises(ValueError, match="expected 4"):
        plots.against_period({"J": [1.0]}, (10.0, 5.0), title="t")
    with pytest.raises(ValueError, match="no runs"):
        plots.training_curves([], [("loss", "y", None, None)], title="t")


def test_one_csv_writer_keeps_every_line_the_header_s_width(tmp_path):
    from tdcr_lib.report import write_csv

    path = write_csv(tmp_path / "t.csv", ["name", "value", "n"], [["a, b", 0.1234567891, 3], ["c", 2.0, "x"]])
    lines = path.read_text().splitlines()
    assert lines == ["name,value,n", "a; b,0.123457,3", "c,2.000000,x"]
    assert all(len(line.split(",")) == 3 for line in lines)
    with pytest.raises(ValueError, match="row 1 has 2 values, the header 3"):
        write_csv(tmp_path / "u.csv", ["name", "value", "n"], [["a", 1.0, 1], ["b", 2.0]])
