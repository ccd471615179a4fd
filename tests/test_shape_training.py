"""Shape-NODE training, metrics, checkpoints and the shipped pretrained models."""

from dataclasses import replace

import numpy as np
import pytest
import torch

from tdcr_lib import (
    CheckpointError,
    RobotSpec,
    Shape,
    ShapeNODE,
    ShapeNODEConfig,
    ShapeTrainConfig,
    load_checkpoint,
    load_dataset,
    load_pretrained,
    make_dataset,
    prior_shape,
    shape_errors,
    train_shape_node,
)
from tdcr_lib.learning.checkpoint import pretrained_path, save_checkpoint, weights_sha256
from tdcr_lib.learning.shape_training import predict, split_indices
from tdcr_lib.pretrained import model_from_checkpoint
from tdcr_lib.report import repo_root

SMALL = ShapeTrainConfig(
    iterations=40,
    batch_size=32,
    n_val=40,
    n_test=20,
    eval_every=20,
    model=ShapeNODEConfig(solver="lie_euler", hidden=(64, 64)),
)


@pytest.fixture(scope="module")
def ds2():
    return make_dataset(RobotSpec.paper(2), 300, seed=11, progress=False)


def test_split_is_seeded_disjoint_and_complete():
    cfg = ShapeTrainConfig(n_val=30, n_test=10, batch_size=16)
    a, b = split_indices(100, cfg), split_indices(100, cfg)
    assert all(np.array_equal(a[k], b[k]) for k in a)
    assert len(a["test"]) == 10 and len(a["val"]) == 30 and len(a["train"]) == 60
    assert len(set(np.concatenate(list(a.values())))) == 100
    c = split_indices(100, replace(cfg, split_seed=1))
    assert not np.array_equal(a["test"], c["test"])
    with pytest.raises(ValueError, match="dataset has 50 samples; needs at least"):
        split_indices(50, cfg)


def test_shape_errors_by_hand():
    pts = torch.zeros(2, 3, 3, dtype=torch.float64)
    truth = Shape(
        points=pts, s=torch.zeros(2, 3), tip=pts[:, -1], tip_rotation=torch.eye(3).expand(2, 3, 3), points_per_segment=3
    )
    moved = pts.clone()
    moved[0, 1:, 0] = 1e-3  # +1 mm in x on both non-base points of sample 0
    moved[1, 1:, 0] = -1e-3
    moved[:, 2, 2] = 2e-3  # tips +2 mm in z
    pred = Shape(
        points=moved, s=torch.zeros(2, 3), tip=moved[:, -1], tip_rotation=truth.tip_rotation, points_per_segment=3
    )
    e = shape_errors(pred, truth)
    assert e["rmse_x"] == pytest.approx(1.0) and e["std_x"] == pytest.approx(1.0)
    assert e["rmse_y"] == 0.0
    assert e["rmse_z"] == pytest.approx(np.sqrt(2.0)) and e["std_z"] == pytest.approx(1.0)
    assert e["tip_rmse_z"] == pytest.approx(2.0) and e["tip_dist"] == pytest.approx(np.sqrt(5.0))
    with pytest.raises(ValueError, match="shapes differ"):
        shape_errors(
            pred,
            Shape(
                points=pts[:, :2],
                s=torch.zeros(2, 2),
                tip=pts[:, 1],
                tip_rotation=truth.tip_rotation,
                points_per_segment=2,
            ),
        )


def test_training_beats_the_prior_and_is_deterministic(ds2, tmp_path):
    spec = ds2.spec
    model, hist = train_shape_node(spec, ds2, SMALL, progress=False, checkpoint=tmp_path / "m.pt")
    split = hist["split"]
    prior = shape_errors(prior_shape(ds2.actions_tensor(split["val"]), spec), ds2.shape(split["val"]))
    assert hist["best_val_mean_dist_mm"] < 0.7 * prior["mean_dist"], (hist["val_mean_dist_mm"], prior)
    assert hist["iteration"] == [20, 40] and len(hist["train_loss_mm"]) == 2
    _, again = train_shape_node(spec, ds2, SMALL, progress=False)
    assert again["val_mean_dist_mm"] == hist["val_mean_dist_mm"]
    # the checkpoint reloads to the same model and records what made it
    record = load_checkpoint(tmp_path / "m.pt", "shape_node")
    assert record["train_config"]["iterations"] == 40 and record["dataset"]["sha256"] == ds2.checksum()
    assert record["metrics"]["test"] == hist["test_metrics"]
    assert record["git_commit"]
    loaded = model_from_checkpoint(record)
    a = ds2.actions_tensor(split["test"], dtype=torch.float32)
    assert torch.equal(predict(loaded, a).points, predict(model, a).points)


def test_training_refuses_mismatched_data(ds2):
    with pytest.raises(ValueError, match="different robot spec"):
        train_shape_node(RobotSpec.paper(3), ds2, SMALL, progress=False)
    with pytest.raises(ValueError, match="loss must be 'l2' or 'mse'"):
        ShapeTrainConfig(loss="huber")


def _saved(tmp_path):
    spec = RobotSpec.paper(1)
    m = ShapeNODE(spec)
    return save_checkpoint(tmp_path / "c.pt", m, "shape_node", model_config=m.config.to_dict(), spec=spec), m


def test_corrupt_checkpoints_are_named(tmp_path):
    path, _ = _saved(tmp_path)
    data = path.read_bytes()
    (tmp_path / "trunc.pt").write_bytes(data[: len(data) // 2])
    with pytest.raises(CheckpointError, match=r"trunc.pt: unreadable or corrupt checkpoint"):
        load_checkpoint(tmp_path / "trunc.pt")
    torch.save({"weights": torch.zeros(2)}, tmp_path / "foreign.pt")
    with pytest.raises(CheckpointError, match=r"foreign.pt: not a tdcr_lib checkpoint \(missing"):
        load_checkpoint(tmp_path / "foreign.pt")
    with pytest.raises(CheckpointError, match="holds a 'shape_node' model, expected 'control_node'"):
        load_checkpoint(path, "control_node")
    record = torch.load(path, weights_only=True)
    record["state_dict"]["layers.0.weight"][0, 0] = float("nan")
    torch.save(record, tmp_path / "nan.pt")
    with pytest.raises(CheckpointError, match=r"nan.pt: the weights do not match their recorded sha256"):
        load_checkpoint(tmp_path / "nan.pt")
    record["weights_sha256"] = weights_sha256(record["state_dict"])  # NaN weights with a matching digest
    torch.save(record, tmp_path / "nan.pt")
    with pytest.raises(CheckpointError, match=r"non-finite values in \['layers.0.weight'\]"):
        load_checkpoint(tmp_path / "nan.pt")
    record = torch.load(path, weights_only=True)
    record["state_dict"]["layers.0.weight"] = torch.zeros(3, 3)
    record["weights_sha256"] = weights_sha256(record["state_dict"])
    torch.save(record, tmp_path / "shape.pt")
    with pytest.raises(CheckpointError, match="weights do not fit the shape_node architecture"):
        model_from_checkpoint(load_checkpoint(tmp_path / "shape.pt"), path=tmp_path / "shape.pt")
    with pytest.raises(CheckpointError, match="no such checkpoint file"):
        load_checkpoint(tmp_path / "missing.pt")


def test_checkpoints_with_unsafe_metadata_are_refused_at_save(tmp_path):
    spec = RobotSpec.paper(1)
    m = ShapeNODE(spec)
    with pytest.raises(CheckpointError, match="weights_only loading refuses"):
        save_checkpoint(
            tmp_path / "bad.pt",
            m,
            "shape_node",
            model_config=m.config.to_dict(),
            spec=spec,
            metrics={"torch": torch.__version__},
        )  # a TorchVersion, not a plain str
    assert not (tmp_path / "bad.pt").exists() and not (tmp_path / "bad.pt.tmp").exists()


def test_checkpoint_overrides_change_the_solver_not_the_weights(tmp_path):
    path, m = _saved(tmp_path)
    other = model_from_checkpoint(load_checkpoint(path), solver="rk4", dtype=torch.float64)
    assert other.config.solver == "rk4" and other.dtype == torch.float64
    assert torch.equal(other.layers[0].weight.float(), m.layers[0].weight)


@pytest.mark.parametrize("k", [1, 2, 3, 4])
def test_shipped_models_reproduce_their_recorded_metrics(k):
    """The files in data/ are what `python -m tdcr_lib train` made: each loads with
    weights_only, names its commit and dataset, and re-evaluating it on the shipped test
    set gives the metrics it recorded."""
    test = load_dataset(repo_root() / "data" / "eval" / f"shape_test_{k}seg.npz", RobotSpec.paper(k))
    for variant in (None, "plain"):
        model = load_pretrained("shape_node", n_segments=k, variant=variant)
        meta = model.checkpoint_metadata
        assert meta["dataset"]["n_train"] >= 20_000 and meta["train_config"]["iterations"] == 10_000
        assert len(test) == 50 and meta["dataset"]["test_indices"] and meta["git_commit"] != "unknown"
        again = shape_errors(predict(model, test.actions_tensor(dtype=torch.float32)), test.shape())
        # float32 positions round at ~2e-5 mm (0.15 m * 2^-23); another CPU or thread count may
        # sum in another order, so the metrics must come back to that rounding, not bit for bit
        for key, value in meta["metrics"]["test"].items():
            assert again[key] == pytest.approx(value, rel=1e-3, abs=2e-4), (k, variant, key)
        assert model.config.prior == (variant is None)


def test_load_pretrained_errors():
    with pytest.raises(ValueError, match="unknown pretrained model kind 'policy'"):
        load_pretrained("policy", n_segments=3)
    with pytest.raises(CheckpointError, match="no pretrained shape_node for 7 segments"):
        load_pretrained("shape_node", n_segments=7)
    assert pretrained_path("shape_node", 3, "plain").name == "shape_node_plain_3seg.pt"
