"""The clearance filter (:mod:`tdcr_lib.control.safety`): inert away from obstacles, the nearest
command whose modelled body keeps the margin, the wrapped policy told what was sent, bad input,
and a closed loop through an obstacle on the reference."""

import numpy as np
import pytest
import torch

from tdcr_lib import Regime, RobotSpec, SimRobot, track
from tdcr_lib.control.safety import ClearanceFilter
from tdcr_lib.experiments import study
from tdcr_lib.robots.obstacles import Sphere, pack
from tdcr_lib.rods.prior import prior_shape

SPEC = RobotSpec.paper(3)


def prior(a):
    return prior_shape(a, SPEC, points_per_segment=11)


class Fixed:
    """A policy that proposes one command and remembers what the filter sent."""

    def __init__(self, command):
        self.command, self.sent = command, None

    def reset(self, obs):
        pass

    def act(self, obs, targets):
        return self.command.clone()

    def command_sent(self, c):
        self.sent = c.clone()


def _bent():
    c = torch.zeros(2, 9, dtype=torch.float64)
    c[:, 1] = 0.004  # segment 1 bends
    c[:, 4] = 0.004
    return c


def test_filter_is_inert_away_from_obstacles_and_without_any():
    flt = ClearanceFilter(Fixed(_bent()), prior, SPEC)
    zero = torch.zeros(2, 9, dtype=torch.float64)
    far = pack([Sphere((0.2, 0.2, 0.1), 0.01)], 2)
    out, changed = flt.filter(_bent(), far, zero)
    assert not changed and torch.equal(out, _bent())


def test_filter_sends_the_nearest_command_that_keeps_the_margin():
    c0 = _bent()
    last = 0.6 * c0  # the last command sent, on the way
    tip = prior(c0).points[0, -1]
    sphere = Sphere(tuple(float(v) for v in tip), 0.006)  # the proposal's tip would sit in its centre
    obst = pack([sphere], 2)
    flt = ClearanceFilter(Fixed(c0), prior, SPEC, margin=0.010)
    assert float(flt.clearances(last, obst).min()) > 0.020  # the last command kept clear
    assert float(flt.clearances(c0, obst).min()) < 0  # the proposal collides
    c, changed = flt.filter(c0, obst, last)
    assert changed
    after = flt.clearances(c, obst).min(-1).values
    assert bool((after > 0.0095).all()), after  # the margin, to the linearisation's error
    # nearer to the proposal than the (safe) last command is, and not a mere scaling back towards it
    assert bool(((c - c0).norm(dim=-1) < 0.7 * (last - c0).norm(dim=-1)).all())
    assert not torch.allclose(c / c.norm(dim=-1, keepdim=True), c0 / c0.norm(dim=-1, keepdim=True), atol=1e-3)


def test_filter_tells_the_policy_what_it_sent_and_counts_its_steps():
    from tdcr_lib.robots.robot import Observation

    c0 = _bent()
    tip = prior(c0).points[0, -1]
    inner = Fixed(c0)
    flt = ClearanceFilter(inner, prior, SPEC)
    obs = Observation(
        tip=prior(0.6 * c0).tip,
        points=None,
        actions=0.6 * c0,
        time=0.0,
        obstacles=(Sphere(tuple(float(v) for v in tip), 0.006),),
    )
    flt.reset(obs)
    sent = flt.act(obs, torch.zeros(2, 1, 3, dtype=torch.float64))
    assert flt.steps_filtered == 1 and torch.equal(inner.sent, sent) and not torch.allclose(sent, c0)
    free = Observation(tip=obs.tip, points=None, actions=obs.actions, time=0.0)
    assert torch.equal(flt.act(free, torch.zeros(2, 1, 3, dtype=torch.float64)), c0)  # nothing to keep clear of
    assert flt.steps_filtered == 1


def test_lab_policy_takes_the_sent_command_as_its_last(tmp_path):
    from tdcr_lib import load_pretrained
    from tdcr_lib.robots.robot import Observation

    sn = load_pretrained("shape_node", n_segments=3)
    pol = load_pretrained("control_node", n_segments=3, variant="lab")
    pol.shape_model = sn.inference_engine()
    q = torch.zeros(2, 9, dtype=torch.float64)
    pol.reset(None)
    pol.act(
        Observation(tip=sn.inference_engine()(q).tip, points=None, actions=q, time=0.0),
        torch.zeros(2, 5, 3, dtype=torch.float64) + 0.1,
    )
    pol.command_sent(torch.full((2, 9), 0.001, dtype=torch.float64))
    assert torch.allclose(pol._lab_state["command"].double(), torch.full((2, 9), 0.001, dtype=torch.float64))
    with pytest.raises(ValueError, match=r"command_sent needs \(2, 9\)"):
        pol.command_sent(torch.zeros(3, 9))


@pytest.mark.parametrize(
    "kw, match",
    [({"margin": -0.01}, "margin and band"), ({"sweeps": 0}, "sweeps"), ({"fd_step": 0.0}, "fd_step")],
)
def test_bad_filter_settings_are_value_errors(kw, match):
    with pytest.raises(ValueError, match=match):
        ClearanceFilter(Fixed(_bent()), prior, SPEC, **kw)


def test_non_finite_command_is_refused_by_name():
    c = _bent()
    c[1, 3] = float("nan")
    obst = pack([Sphere((0.0, 0.0, 0.1), 0.006)], 2)
    with pytest.raises(ValueError, match="command must be finite.*1 non-finite"):
        ClearanceFilter(Fixed(c), prior, SPEC).filter(c, obst, torch.zeros(2, 9, dtype=torch.float64))


def test_filter_keeps_the_lab_policy_clear_of_a_sphere_on_its_reference():
    """The closed loop of notebook 04, section 9, shortened: the lab regime, a sphere on the
    circle; the lab policy alone runs into it, behind the filter it goes round."""
    from tdcr_lib import load_pretrained
    from tdcr_lib import trajectories as tr

    sn = load_pretrained("shape_node", n_segments=3)
    eng, lab = sn.inference_engine(), Regime.lab()
    ref = study.trajectories_at(10.0, lab.dt)["circle"]
    ref = ref[: len(ref) // 4]  # the first quarter: past the sphere at 60 degrees
    on = (Sphere((0.05 * np.cos(np.pi / 3), 0.05 * np.sin(np.pi / 3), tr.DEFAULT_HEIGHT), 0.008),)

    def policy():
        p = load_pretrained("control_node", n_segments=3, variant="lab")
        p.shape_model, p.latency = eng, lab.latency
        return p

    alone = track(policy(), SimRobot(SPEC, regime=lab, seed=3, obstacles=on), ref, settle=50).metrics
    flt = ClearanceFilter(policy(), eng, SPEC)
    safe = track(flt, SimRobot(SPEC, regime=lab, seed=3, obstacles=on), ref, settle=50).metrics
    assert alone["collisions"] > 0
    assert safe["collisions"] == 0 and safe["min_clearance"] > 0 and flt.steps_filtered > 0


def test_a_point_the_commands_cannot_move_out_of_the_margin_does_not_freeze_the_filter():
    """A post so near the axis that the fixed base is inside the margin (7.6 mm, no command moves
    it): the filter holds such points where they are and leaves the rest of the command to the
    policy, so a proposal that bends away from the post passes nearly unchanged."""
    from tdcr_lib.robots.obstacles import Cylinder

    post = pack([Cylinder((0.005, -0.022), 0.006, z_max=0.072)], 2)
    flt = ClearanceFilter(Fixed(_bent()), prior, SPEC)
    zero = torch.zeros(2, 9, dtype=torch.float64)
    base = flt.clearances(zero, post)[:, 0]
    assert bool((base < flt.margin).all())  # the base itself sits inside the margin
    away = zero.clone()
    away[:, 2] = 0.004  # bend segment 1 toward +y, away from the post at -y
    assert float(flt.clearances(away, post).min()) >= float(flt.clearances(zero, post).min()) - 1e-6
    c, _ = flt.filter(away, post, zero)
    assert bool(torch.isfinite(c).all())
    assert float((c - away).norm(dim=-1).max()) < 0.1 * float(away.norm(dim=-1).max()), (c, away)
    after = flt.clearances(c, post).min(-1).values
    assert bool((after >= flt.clearances(zero, post).min(-1).values - 2e-4).all())  # no point came closer
