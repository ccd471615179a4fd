"""The network fitted to the Shape-NODE's tip Jacobian (``learning.jacobian_net``): its stencil,
its fit, its checkpoint (stored in half precision, loaded in float64), the law on it, and the
shipped file against fresh central differences of the shipped Shape-NODE."""

import numpy as np
import pytest
import torch

from tdcr_lib import Regime, RobotSpec, load_pretrained
from tdcr_lib.control.controllers import JacobianPolicy, compensated_law
from tdcr_lib.learning.checkpoint import CheckpointError, load_checkpoint, pretrained_path
from tdcr_lib.learning.jacobian_net import (
    STORAGE_DTYPE,
    JacobianNet,
    JacobianNetConfig,
    JacobianTrainConfig,
    central_jacobians,
    jacobian_errors,
    train_jacobian_net,
)
from tdcr_lib.pretrained import model_from_checkpoint
from tdcr_lib.robots.robot import Observation
from tdcr_lib.rods.prior import prior_shape

SPEC = RobotSpec.paper(3)


@pytest.fixture(scope="module")
def shape_node():
    return load_pretrained("shape_node", n_segments=3)


def _actions(n, seed):
    return torch.from_numpy(SPEC.sample_actions(n, np.random.default_rng(seed))) * 0.98


def test_the_stencil_is_the_derivative():
    """On the kinematic prior (a closed form autograd differentiates) the central differences
    are its Jacobian."""
    a = _actions(5, 0)
    jac = central_jacobians(lambda x: prior_shape(x, SPEC), a, chunk=2)
    x = a.clone().requires_grad_(True)
    tip = prior_shape(x, SPEC).tip
    ref = torch.stack([torch.autograd.grad(tip[:, i].sum(), x, retain_graph=True)[0] for i in range(3)], 1)
    torch.testing.assert_close(jac, ref, rtol=1e-6, atol=1e-8)


def test_the_network_names_bad_input():
    net = JacobianNet(SPEC, JacobianNetConfig(width=8, depth=1))
    assert net(_actions(4, 1)).shape == (4, 3, 9)
    with pytest.raises(ValueError, match=r"actions must have shape \(B, 9\), got \(4, 8\)"):
        net(torch.zeros(4, 8))
    with pytest.raises(ValueError, match="non-finite"):
        net(torch.full((1, 9), float("nan")))
    with pytest.raises(ValueError, match=r"scale must be positive and finite with shape \(3, 9\)"):
        JacobianNet(SPEC, scale=torch.zeros(3, 9))
    with pytest.raises(ValueError, match="width and depth must be >= 1"):
        JacobianNetConfig(width=0)
    with pytest.raises(ValueError, match="unknown JacobianNetConfig fields"):
        JacobianNetConfig.from_dict({"width": 8, "heads": 2})
    with pytest.raises(ValueError, match="n_train must be >= 1"):
        JacobianTrainConfig(n_train=0)


def test_a_short_fit_learns_and_its_checkpoint_loads_in_float64(shape_node, tmp_path):
    cfg = JacobianTrainConfig(n_train=800, n_val=200, iterations=2000, eval_every=500, batch_size=128)
    untrained = JacobianNet(SPEC, JacobianNetConfig(width=64, depth=2))
    path = tmp_path / "jacobian_net_3seg.pt"
    net, metrics = train_jacobian_net(shape_node, cfg, JacobianNetConfig(width=64, depth=2), checkpoint=path)
    assert net.dtype == torch.float64 and len(metrics["history"]["val_mean"]) == 4
    a = _actions(100, 7)
    jac = central_jacobians(shape_node.inference_engine(), a)
    before, after = jacobian_errors(untrained, a, jac), jacobian_errors(net, a, jac)
    assert after["median"] < 0.5 * before["median"] and after["median"] < 0.3
    assert metrics["val_mean"] == min(metrics["history"]["val_mean"])  # the best held-out weights kept
    record = load_checkpoint(path, "jacobian_net")
    assert all(v.dtype == STORAGE_DTYPE for v in record["state_dict"].values())
    assert record["shape_model_sha256"] == shape_node.checkpoint_metadata["weights_sha256"]
    assert record["train_config"]["n_train"] == 800 and record["model_config"] == {"width": 64, "depth": 2}
    loaded = model_from_checkpoint(record, path=path)
    assert loaded.dtype == torch.float64
    stored = jacobian_errors(loaded, a, jac)
    assert abs(stored["median"] - after["median"]) < 1e-3  # half-precision storage costs nothing that counts
    torch.testing.assert_close(loaded(a), net(a), rtol=5e-3, atol=5e-3 * float(jac.abs().mean()))
    bad = tmp_path / "bad.pt"
    bad.write_bytes(path.read_bytes()[:-100])
    with pytest.raises(CheckpointError):
        load_checkpoint(bad, "jacobian_net")


def test_the_law_on_a_jacobian_net_is_the_law_on_that_jacobian(shape_node):
    """A law given a ``jacobian_net`` that returns the engine's own central differences decides
    as the law on the engine does; the open loop and the avoidance, which need more than the
    Jacobian, refuse one."""
    engine = shape_node.inference_engine()
    exact = lambda a: central_jacobians(engine, a)  # noqa: E731
    regime = Regime.lab()
    kw = dict(gain=0.3, servo_tau=0.15, backlash=2e-4)
    ours = compensated_law(SPEC, engine, regime, jacobian_net=exact, **kw)
    ref = compensated_law(SPEC, engine, regime, jacobian="central", **kw)
    q = _actions(2, 3)
    tip = engine(q).tip
    window = tip.unsqueeze(1) + 0.003
    for t in range(5):
        obs = Observation(tip=None if t == 3 else tip, points=None, actions=q, time=0.1 * t)
        a = ours.skip(obs, window) if t == 3 else ours.act(obs, window)
        b = ref.skip(obs, window) if t == 3 else ref.act(obs, window)
        torch.testing.assert_close(a, b, rtol=0, atol=1e-12)
        q, tip = a, engine(a).tip
    with pytest.raises(ValueError, match="jacobian_net gives the Jacobian only"):
        JacobianPolicy(SPEC, engine, feedback=False, jacobian_net=exact)
    with pytest.raises(ValueError, match="jacobian_net gives the Jacobian only"):
        JacobianPolicy(SPEC, engine, avoid=True, jacobian_net=exact)


@pytest.mark.skipif(not pretrained_path("jacobian_net", 3).is_file(), reason="no shipped JacobianNet")
def test_the_shipped_network_matches_fresh_central_differences(shape_node):
    """The shipped file, trained through the shipped Shape-NODE (its weights' digest recorded),
    against central differences of that Shape-NODE at actions no fit saw (another seed)."""
    net = load_pretrained("jacobian_net", n_segments=3)
    meta = net.checkpoint_metadata
    assert meta["shape_model_sha256"] == shape_node.checkpoint_metadata["weights_sha256"]
    a = _actions(300, 12345)
    err = jacobian_errors(net, a, central_jacobians(shape_node.inference_engine(), a))
    assert err["median"] < 0.02 and err["p95"] < 0.06, err
    assert abs(err["median"] - meta["metrics"]["val_median"]) < 0.005  # the recorded score holds on new actions


def test_the_closed_loop_check_runs_each_row_both_ways(shape_node):
    """``jacobian-check``'s table: with a "fitted" Jacobian that is the engine's own central
    differences, every fitted row repeats its central-difference row to the last digit."""
    from tdcr_lib.experiments.control_study import BACKLASH_INVERSE, RESIDUAL, fitted_jacobian_check

    engine = shape_node.inference_engine()
    md = fitted_jacobian_check(
        SPEC, shape_node, lambda a: central_jacobians(engine, a), n_runs=1, helix_runs=1, period=3.0, progress=False
    )
    lines = [line for line in md.splitlines() if line.startswith("| ") and "---" not in line][1:]
    assert [line.split(" | ")[0][2:] for line in lines] == [
        f"{BACKLASH_INVERSE}, K = 0.3, central differences",
        f"{RESIDUAL}, central differences",
        f"{BACKLASH_INVERSE}, K = 0.3, fitted Jacobian",
        f"{RESIDUAL}, fitted Jacobian",
    ]
    cells = [line.strip(" |").split(" | ") for line in lines]
    assert cells[0][1:-1] == cells[2][1:-1] and cells[1][1:-1] == cells[3][1:-1]
    assert cells[2][-1] == "1.000" and cells[3][-1] == "1.000"
