"""The shared central-difference stencil (tdcr_lib.rods.differences)."""

import pytest
import torch

from tdcr_lib.rods.differences import central_difference, central_stencil


def test_the_stencil_lays_out_the_centre_then_plus_then_minus_each_action():
    a = torch.tensor([[1.0, 2.0], [3.0, 4.0]], dtype=torch.float64)
    x = central_stencil(a, 0.5, centre=True)
    assert x.shape == (2 * 5, 2) and x.dtype == torch.float64
    assert torch.equal(x[:5], torch.tensor([[1.0, 2.0], [1.5, 2.0], [1.0, 2.5], [0.5, 2.0], [1.0, 1.5]]))
    assert torch.equal(central_stencil(a, 0.5), x.reshape(2, 5, 2)[:, 1:].reshape(-1, 2))


def test_the_difference_is_exact_on_a_quadratic_and_keeps_trailing_dimensions():
    gen = torch.Generator().manual_seed(0)
    a = torch.randn(4, 3, generator=gen, dtype=torch.float64)
    m = torch.randn(5, 3, generator=gen, dtype=torch.float64)

    def f(x):  # (K, 3) -> (K, 5): a linear map plus a square per output, derivative m + 2 x
        return x @ m.T + (x**2).sum(-1, keepdim=True)

    for centre in (False, True):
        d = central_difference(f(central_stencil(a, 1e-3, centre=centre)), 3, 1e-3, centre=centre)  # (B, 3, 5)
        exact = m.T.unsqueeze(0) + 2 * a.unsqueeze(-1)
        assert d.shape == (4, 3, 5)
        torch.testing.assert_close(d, exact, rtol=0, atol=1e-9)
    centre_values = f(central_stencil(a, 1e-3, centre=True)).reshape(4, 7, 5)[:, 0]
    torch.testing.assert_close(centre_values, f(a), rtol=0, atol=0)


def test_bad_stencils_are_refused_naming_the_value():
    with pytest.raises(ValueError, match=r"actions must be \(B, n\), got shape \(3,\)"):
        central_stencil(torch.zeros(3), 1e-3)
    with pytest.raises(ValueError, match="step must be positive, got 0"):
        central_stencil(torch.zeros(1, 3), 0)
    with pytest.raises(ValueError, match="7 values do not fill stencils of 6 points"):
        central_difference(torch.zeros(7, 3), 3, 1e-3)
