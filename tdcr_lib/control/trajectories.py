"""Reference tip trajectories of the paper's experiments (§III, §IV), in metres.

Every function returns ``(T, 3)`` float64 positions sampled at ``n`` instants over one
period, in the robot's base frame (base up, z along the unbent backbone). The planar
trajectories lie in the plane ``z = height``, centred on the robot's axis. The default
height, 0.12 m, is where the three-segment robot (150 mm at rest, 60-240 mm with the
extension bounds) reaches every point of them with margin: random actions put the tip at
radius 50-85 mm anywhere between z = -0.07 and 0.14 m (notebook 03 shows the check).

* :func:`circle` -- radius 0.05 m (paper);
* :func:`square` -- sides 0.06 m (paper), traversed at constant speed;
* :func:`s_shape` -- ``x = a cos(2 pi t / T)``, ``y = b sin(4 pi t / T)``, ``a = 0.03``,
  ``b = 0.05``, ``T = 100 s`` (paper; a figure-eight-like curve);
* :func:`ellipse` -- semi-axes 0.05 and 0.03 m (the paper gives none; ours);
* :func:`helix` -- radius 0.03 m, rising 0.03 m over two turns (the payload tests);
* :func:`triangle` and :func:`lissajous` -- the comparison study's unseen trajectories
  (notebook 06): no policy was trained, tuned or evaluated on them before; in
  :data:`UNSEEN`, not in :data:`TRAJECTORIES`.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "circle",
    "square",
    "s_shape",
    "ellipse",
    "helix",
    "triangle",
    "lissajous",
    "TRAJECTORIES",
    "UNSEEN",
    "DEFAULT_HEIGHT",
]

DEFAULT_HEIGHT = 0.12


def _check(n: int) -> int:
    if int(n) < 2:
        raise ValueError(f"a trajectory needs at least 2 samples, got n={n}")
    return int(n)


def _phase(n: int) -> np.ndarray:
    return np.arange(_check(n)) / n  # one period, the end point (= the start) excluded


def circle(n: int = 200, radius: float = 0.05, height: float = DEFAULT_HEIGHT) -> np.ndarray:
    ph = 2 * np.pi * _phase(n)
    return np.stack((radius * np.cos(ph), radius * np.sin(ph), np.full(n, height)), 1)


def ellipse(n: int = 200, a: float = 0.05, b: float = 0.03, height: float = DEFAULT_HEIGHT) -> np.ndarray:
    ph = 2 * np.pi * _phase(n)
    return np.stack((a * np.cos(ph), b * np.sin(ph), np.full(n, height)), 1)


def s_shape(
    n: int = 200, a: float = 0.03, b: float = 0.05, period: float = 100.0, height: float = DEFAULT_HEIGHT
) -> np.ndarray:
    """Paper: ``x = a cos(2 pi t / T)``, ``y = b sin(4 pi t / T)``, ``t`` in ``[0, T)``."""
    t = period * _phase(n)
    return np.stack((a * np.cos(2 * np.pi * t / period), b * np.sin(4 * np.pi * t / period), np.full(n, height)), 1)


def square(n: int = 200, side: float = 0.06, height: float = DEFAULT_HEIGHT) -> np.ndarray:
    """The square's perimeter at constant speed, starting at a corner."""
    u = 4 * _phase(n)  # 0..4 along the four sides
    h = side / 2
    corners = np.array([[h, -h], [h, h], [-h, h], [-h, -h], [h, -h]])
    k = np.floor(u).astype(int)
    frac = (u - k)[:, None]
    xy = corners[k] + frac * (corners[k + 1] - corners[k])
    return np.concatenate((xy, np.full((n, 1), height)), 1)


def helix(
    n: int = 200, radius: float = 0.03, rise: float = 0.03, turns: float = 2.0, height: float = 0.10
) -> np.ndarray:
    """From ``height`` up by ``rise`` over ``turns`` turns."""
    ph = np.linspace(0.0, 1.0, _check(n))
    ang = 2 * np.pi * turns * ph
    return np.stack((radius * np.cos(ang), radius * np.sin(ang), height + rise * ph), 1)


def triangle(n: int = 200, radius: float = 0.045, height: float = DEFAULT_HEIGHT) -> np.ndarray:
    """An equilateral triangle inscribed in a circle of ``radius`` (sides 78 mm), at
    constant speed from its first corner: sharper corners (60 degrees) than the square's."""
    u = 3 * _phase(n)
    ang = np.pi / 2 + 2 * np.pi * np.arange(4) / 3
    corners = radius * np.stack((np.cos(ang), np.sin(ang)), 1)
    k = np.floor(u).astype(int)
    frac = (u - k)[:, None]
    xy = corners[k] + frac * (corners[k + 1] - corners[k])
    return np.concatenate((xy, np.full((n, 1), height)), 1)


def lissajous(n: int = 200, a: float = 0.03, b: float = 0.025, height: float = DEFAULT_HEIGHT) -> np.ndarray:
    """The 3:2 Lissajous curve ``x = a sin(3 phi + pi / 2)``, ``y = b sin(2 phi)``: six
    crossings, curvature changing sign along it, and a tip speed that varies 3:1 (15-63 mm/s
    over a 10 s period, the top of the lab tables' range)."""
    ph = 2 * np.pi * _phase(n)
    return np.stack((a * np.sin(3 * ph + np.pi / 2), b * np.sin(2 * ph), np.full(n, height)), 1)


TRAJECTORIES = {"circle": circle, "square": square, "s_shape": s_shape, "ellipse": ellipse}
"""The four tracking trajectories of Tables II and III, by name."""

UNSEEN = {"triangle": triangle, "lissajous": lissajous}
"""The comparison study's trajectories that no policy met before (generalisation, notebook 06)."""
