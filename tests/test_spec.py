import math

import numpy as np
import pytest
import torch

from tdcr_lib import RobotSpec, check_actions


def test_paper_robots():
    for n in range(1, 5):
        spec = RobotSpec.paper(n)
        assert spec.n_actions == 3 * n
        assert spec.l0 == 0.05 and spec.d == 0.0075 and spec.ds == 0.005
        np.testing.assert_allclose(spec.action_bounds[:3], [0.03, 0.015, 0.015])


@pytest.mark.parametrize("n", [0, 5, -1, 2.5, True, "3"])
def test_bad_segment_count_names_field(n):
    with pytest.raises(ValueError, match="n_segments"):
        RobotSpec.paper(n)


@pytest.mark.parametrize(
    "field,value",
    [
        ("l0", -0.05),
        ("l0", float("nan")),
        ("d", 0.0),
        ("backbone_radius", -1e-3),
        ("youngs_modulus", float("inf")),
        ("pretension", -0.1),
        ("coupling", 1.5),
        ("disk_mass", "x"),
        ("extension_bound", 0.06),
        ("poisson_ratio", 0.7),
    ],
)
def test_bad_field_named(field, value):
    with pytest.raises(ValueError, match=field):
        RobotSpec.paper(3, **{field: value})


def test_bad_vectors():
    with pytest.raises(ValueError, match="gravity"):
        RobotSpec(gravity=(0, 0))
    with pytest.raises(ValueError, match="mount_rotation"):
        RobotSpec(mount_rotation=(2, 0, 0, 0, 1, 0, 0, 0, 1))
    with pytest.raises(ValueError, match="gravity"):
        RobotSpec(gravity=(0, float("nan"), -9.81))


def test_dict_round_trip_and_unknown_keys():
    spec = RobotSpec.paper(2, coupling=0.9)
    assert RobotSpec.from_dict(spec.to_dict()) == spec
    with pytest.raises(ValueError, match="bogus"):
        RobotSpec.from_dict({**spec.to_dict(), "bogus": 1})


def test_derived_quantities():
    spec = RobotSpec.paper(3)
    assert spec.bending_stiffness == pytest.approx(60e9 * math.pi * 0.0007**4 / 4)
    assert spec.buckling_load() == pytest.approx(math.pi**2 * spec.bending_stiffness / (4 * 0.15**2))
    # the calibrated robot keeps 20 g below half its upright buckling load, even fully extended
    assert 0.02 * 9.81 < 0.5 * spec.buckling_load(3 * (spec.l0 + spec.extension_bound))


def test_check_actions_errors_name_the_value():
    spec = RobotSpec.paper(2)
    with pytest.raises(ValueError, match=r"\(B, 6\)"):
        check_actions(torch.zeros(3, 5), spec)
    a = torch.zeros(2, 6)
    a[1, 4] = 0.02
    with pytest.raises(ValueError, match=r"actions\[1, 4\] = 0.02 .*tendon displacement"):
        check_actions(a, spec)
    a = torch.zeros(2, 6, dtype=torch.float64)
    a[0, 3] = float("nan")
    with pytest.raises(ValueError, match=r"actions\[0, 3\] is nan"):
        check_actions(a, spec)
    check_actions(np.full((4, 6), 0.015) * np.array([1, 1, -1, 1, 1, 1]), spec)  # on the bound is fine
