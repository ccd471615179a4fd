"""The compensated law reading its frames through the model (JacobianPolicy(offset_weight=))."""

import math

import numpy as np
import pytest
import torch

from tdcr_lib import Regime, RobotSpec, SimRobot, load_pretrained, study, track
from tdcr_lib import trajectories as tr
from tdcr_lib.control.controllers import JacobianPolicy, compensated_law, prior_shape

SPEC = RobotSpec.paper(3)
LAB = Regime.lab()


@pytest.mark.parametrize("w", [0.0, -0.1, 1.5, math.nan])
def test_an_offset_weight_outside_0_1_is_refused_naming_it(w):
    with pytest.raises(ValueError, match=rf"offset_weight must be in \(0, 1\].*got {w}"):
        compensated_law(SPEC, None, LAB, gain=0.5, servo_tau=0.15, offset_weight=w)


def test_an_offset_weight_needs_the_compensated_law():
    with pytest.raises(ValueError, match="offset_weight=0.1 needs compensate=True"):
        JacobianPolicy(SPEC, offset_weight=0.1)
    with pytest.raises(
        ValueError, match=r"offset filter \(offset_weight=0.1, offset_gate=None\) is for the compensated"
    ):
        study.classical_controller(study.OPEN_LOOP, SPEC, None, offset_weight=0.1)


def test_the_running_offset_starts_at_the_first_frame_moves_by_the_weight_and_holds_unseen_rows():
    law = compensated_law(SPEC, None, LAB, gain=0.5, servo_tau=0.15, offset_weight=0.25)  # the prior as model
    then = torch.from_numpy(SPEC.sample_actions(2, np.random.default_rng(0))) * 0.5
    tip = prior_shape(then, SPEC).tip.to(torch.float64)
    o1 = torch.tensor([[1e-3, 0.0, 0.0], [0.0, 2e-3, 0.0]], dtype=torch.float64)
    both = torch.ones(2, dtype=torch.bool)
    torch.testing.assert_close(law._through_model(tip + o1, then, both), tip + o1, rtol=0, atol=1e-15)
    o2 = o1 + 4e-3
    first_only = torch.tensor([True, False])
    est = law._through_model(tip + o2, then, first_only)
    torch.testing.assert_close(est[0], (tip + o1 + 1e-3)[0], rtol=0, atol=1e-15)  # 1/4 of the 4 mm step
    torch.testing.assert_close(est[1], (tip + o1)[1], rtol=0, atol=1e-15)  # not seen: kept
    q = torch.zeros(2, 9, dtype=torch.float64)
    law.reset_rows(torch.tensor([False, True]), q, tip, tip)  # a restart: its frame sets the offset
    torch.testing.assert_close(law._offset[1], (tip - prior_shape(q, SPEC).tip)[1], rtol=0, atol=1e-15)
    law.reset(None)
    assert law._offset is None


def test_a_weight_of_one_is_the_law_as_it_was():
    eng = load_pretrained("shape_node", n_segments=3).inference_engine()
    ref = tr.circle(30)
    runs = [
        track(
            study.classical_controller(study.COMPENSATED, SPEC, eng, gain=0.5, regime=LAB, servo_tau=0.15, **kw),
            SimRobot(SPEC, regime=LAB, batch=1, seed=3),
            ref,
            settle=5,
        )
        for kw in ({}, {"offset_weight": 1.0})
    ]
    assert np.array_equal(runs[0].actions, runs[1].actions)


def test_reading_the_frames_through_the_model_cuts_the_camera_noise_in_the_paper_regime():
    """On the quasi-static robot the Shape-NODE is near exact, so the camera's noise is most of
    the feedback laws' error (open loop, which never reads it, tracks at about a tenth of theirs):
    with the offset weight 0.1 the law's RMSE falls to well under 0.7 of the frame-as-measured law's."""
    eng = load_pretrained("shape_node", n_segments=3).inference_engine()
    paper = Regime.paper()
    ref = tr.circle(100)
    rmse = {}
    for w in (1.0, 0.1):
        law = study.classical_controller(study.COMPENSATED, SPEC, eng, gain=0.5, regime=paper, offset_weight=w)
        run = track(law, SimRobot(SPEC, regime=paper, batch=2, seed=4), ref, settle=10)
        rmse[w] = float(np.mean([run.metrics[f"rmse_{a}"] for a in "xyz"]))
    assert rmse[0.1] < 0.7 * rmse[1.0], rmse


def test_the_gate_takes_an_innovation_the_noise_cannot_explain_at_once_and_noise_at_its_square():
    law = compensated_law(SPEC, None, LAB, gain=0.5, servo_tau=0.15, offset_weight=0.03, offset_gate=5.0)
    then = torch.zeros(1, 9, dtype=torch.float64)
    tip = prior_shape(then, SPEC).tip.to(torch.float64)
    seen = torch.ones(1, dtype=torch.bool)
    law._through_model(tip, then, seen)  # the first frame: offset 0
    sigma = law.offset_noise
    small = torch.tensor([[2 * sigma, 0.0, 0.0]], dtype=torch.float64)  # (2 / 5)^2 = 0.16 of it taken
    torch.testing.assert_close(law._through_model(tip + small, then, seen) - tip, 0.16 * small, rtol=1e-12, atol=0)
    law._offset = torch.zeros(1, 3, dtype=torch.float64)
    tiny = small / 20  # (0.1 / 5)^2 = 0.0004, under the floor: the weight 0.03
    torch.testing.assert_close(law._through_model(tip + tiny, then, seen) - tip, 0.03 * tiny, rtol=1e-12, atol=0)
    law._offset = torch.zeros(1, 3, dtype=torch.float64)
    jump = torch.tensor([[0.0, 6 * sigma, 0.0]], dtype=torch.float64)  # beyond 5 sigma: all of it
    torch.testing.assert_close(law._through_model(tip + jump, then, seen) - tip, jump, rtol=1e-12, atol=0)


def test_a_bad_gate_or_noise_is_refused_naming_it():
    with pytest.raises(ValueError, match="offset_gate must be a positive multiple of the noise, got -1"):
        compensated_law(SPEC, None, LAB, gain=0.5, servo_tau=0.15, offset_weight=0.1, offset_gate=-1.0)
    with pytest.raises(ValueError, match="offset_gate needs offset_weight < 1"):
        compensated_law(SPEC, None, LAB, gain=0.5, servo_tau=0.15, offset_gate=5.0)
    with pytest.raises(ValueError, match="offset_noise must be a positive distance"):
        compensated_law(SPEC, None, LAB, gain=0.5, servo_tau=0.15, offset_weight=0.1, offset_noise=0.0)
    with pytest.raises(
        ValueError, match=r"offset filter \(offset_weight=1.0, offset_gate=5.0\) is for the compensated"
    ):
        study.classical_controller(study.OPEN_LOOP, SPEC, None, offset_gate=5.0)
