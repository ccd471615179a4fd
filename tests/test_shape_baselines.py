"""The comparison study's baseline shape models (end-to-end MLP, recurrent GRU) and the
inner-region training split."""

from dataclasses import replace

import numpy as np
import pytest
import torch

from tdcr_lib import RobotSpec, ShapeTrainConfig, load_checkpoint, make_dataset, train_shape_node
from tdcr_lib.learning.checkpoint import CheckpointError
from tdcr_lib.learning.shape_baselines import (
    ShapeMLP,
    ShapeMLPConfig,
    ShapeRNN,
    ShapeRNNConfig,
    build_shape_model,
    shape_model_config,
)
from tdcr_lib.learning.shape_node import ShapeNODEConfig
from tdcr_lib.learning.shape_training import action_radius, model_label, predict, region_split, split_indices
from tdcr_lib.pretrained import model_from_checkpoint

SPEC = RobotSpec.paper(3)
MODELS = {"mlp": (ShapeMLP, ShapeMLPConfig(hidden=(32, 32))), "rnn": (ShapeRNN, ShapeRNNConfig(hidden=(24,)))}


@pytest.fixture(scope="module")
def ds3():
    return make_dataset(SPEC, 260, seed=5, progress=False)


def _actions(n, seed=0, dtype=torch.float32):
    return torch.as_tensor(SPEC.sample_actions(n, np.random.default_rng(seed)), dtype=dtype)


@pytest.mark.parametrize("name", sorted(MODELS))
def test_layout_base_tip_and_frame(name):
    cls, cfg = MODELS[name]
    model = cls(SPEC, cfg, seed=1)
    shape = model(_actions(7))
    assert shape.points.shape == (7, 31, 3) and shape.s.shape == (7, 31)
    assert torch.equal(shape.points[:, 0], torch.zeros(7, 3))  # the base is fixed
    assert torch.equal(shape.tip, shape.points[:, -1])
    rot = shape.tip_rotation
    assert torch.allclose(rot.transpose(1, 2) @ rot, torch.eye(3).expand(7, 3, 3), atol=1e-5)
    assert torch.allclose(torch.linalg.det(rot), torch.ones(7), atol=1e-5)
    chord = shape.points[:, -1] - shape.points[:, -2]
    assert torch.allclose(rot[:, :, 2], chord / chord.norm(dim=-1, keepdim=True), atol=1e-5)
    assert model_label(cfg) == name.upper()


@pytest.mark.parametrize("name", sorted(MODELS))
def test_seeded_and_batch_independent(name):
    cls, cfg = MODELS[name]
    a = _actions(5, dtype=torch.float64)
    m1, m2 = cls(SPEC, cfg, seed=3, dtype=torch.float64), cls(SPEC, cfg, seed=3, dtype=torch.float64)
    assert torch.equal(m1(a).points, m2(a).points)
    assert not torch.equal(m1(a).points, cls(SPEC, cfg, seed=4, dtype=torch.float64)(a).points)
    one = torch.cat([m1(a[i : i + 1]).points for i in range(5)])
    assert torch.allclose(one, m1(a).points, atol=1e-12)  # no sample sees another


def test_mlp_starts_near_the_straight_rod():
    model = ShapeMLP(SPEC, ShapeMLPConfig(hidden=(32,)), seed=0)  # one hidden layer
    with torch.no_grad():
        model.layers[-1].weight.zero_()
        model.layers[-1].bias.zero_()
    pts = model(_actions(2)).points
    assert torch.allclose(pts[:, -1, 2], torch.full((2,), 3 * SPEC.l0), atol=1e-6)
    assert torch.allclose(pts[:, :, :2], torch.zeros_like(pts[:, :, :2]))


@pytest.mark.parametrize("name", sorted(MODELS))
def test_bad_input_names_the_value(name):
    cls, cfg = MODELS[name]
    model = cls(SPEC, cfg)
    with pytest.raises(ValueError, match=r"shape \(B, 9\)"):
        model(torch.zeros(2, 6))
    bad = _actions(2)
    bad[1, 4] = float("nan")
    with pytest.raises(ValueError, match="nan|finite"):
        model(bad)
    with pytest.raises(TypeError, match="floating point"):
        model(torch.zeros(2, 9, dtype=torch.int64))
    with pytest.raises(TypeError, match="needs a"):
        cls(SPEC, ShapeNODEConfig())


def test_config_round_trip_and_errors():
    for cfg in (ShapeMLPConfig(), ShapeRNNConfig(hidden=(64, 64)), ShapeNODEConfig(prior=False)):
        assert shape_model_config(cfg.to_dict()) == cfg
    assert ShapeMLPConfig().to_dict()["architecture"] == "mlp"
    with pytest.raises(ValueError, match="unknown shape model architecture 'cnn'"):
        shape_model_config({"architecture": "cnn"})
    with pytest.raises(ValueError, match="one width"):
        ShapeRNN(SPEC, ShapeRNNConfig(hidden=(32, 16)))
    with pytest.raises(TypeError, match="not a shape model config"):
        build_shape_model(SPEC, object())
    assert ShapeTrainConfig.from_dict(ShapeTrainConfig(model=ShapeRNNConfig()).to_dict()).model == ShapeRNNConfig()


@pytest.mark.parametrize("name", sorted(MODELS))
def test_training_learns_and_checkpoint_round_trips(name, ds3, tmp_path):
    _, cfg = MODELS[name]
    train = ShapeTrainConfig(iterations=60, batch_size=32, n_val=40, n_test=20, eval_every=20, lr=3e-3, model=cfg)
    model, hist = train_shape_node(SPEC, ds3, train, progress=False, checkpoint=tmp_path / "m.pt")
    assert hist["val_mean_dist_mm"][-1] < hist["val_mean_dist_mm"][0]
    record = load_checkpoint(tmp_path / "m.pt", "shape_node")
    assert record["model_config"]["architecture"] == name
    again = model_from_checkpoint(record)
    a = ds3.actions_tensor(slice(0, 4), dtype=torch.float32)
    assert torch.equal(predict(again, a).points, predict(model, a).points)
    record["model_config"]["architecture"] = "cnn"
    with pytest.raises(CheckpointError, match="invalid shape model config"):
        model_from_checkpoint(record)


def test_inner_region_split(ds3):
    cfg = ShapeTrainConfig(n_val=40, n_test=20, batch_size=16)
    split = split_indices(len(ds3), cfg)
    inner = region_split(ds3, split, 0.7)
    radius = action_radius(ds3.actions, SPEC)
    limit = float(inner["radius_limit"])
    assert np.all(radius[inner["train"]] <= limit) and np.all(radius[inner["val"]] <= limit)
    assert len(inner["train"]) == pytest.approx(0.7 * len(split["train"]), abs=1)
    assert np.array_equal(inner["test"], split["test"])  # never filtered
    assert set(inner["train"]) <= set(split["train"])
    assert action_radius(np.zeros((1, 9)), SPEC)[0] == 0.0
    assert action_radius(SPEC.action_bounds[None], SPEC)[0] == pytest.approx(1.0)
    with pytest.raises(ValueError, match="train_region"):
        ShapeTrainConfig(train_region=0.0)
    model, hist = train_shape_node(
        SPEC,
        ds3,
        replace(cfg, iterations=4, eval_every=2, train_region=0.7, model=ShapeMLPConfig(hidden=(16,))),
        progress=False,
    )
    assert len(hist["split"]["train"]) == len(inner["train"])
