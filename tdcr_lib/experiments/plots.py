"""The study's recurring figures, so that a notebook calls one function per picture.

Each function draws one figure from results the toolkit already returns (an
:class:`~tdcr_lib.experiments.study.Evaluation`, a training history), saves it to ``path``
when given, and returns the figure; the notebook shows it (``plt.show()``). Lengths are
drawn in millimetres.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

__all__ = [
    "save_figure",
    "draw_obstacle",
    "training_curves",
    "tracking_panels",
    "error_over_time",
    "against_period",
    "against_payload",
    "shape_training",
    "shape_panels",
]

_STYLES = (dict(lw=3.5, alpha=0.45), dict(lw=1.2, ls="--"), dict(lw=1.0, ls=":"))


def save_figure(fig, path: str | Path | None = None, dpi: int = 110, rect: tuple | None = None):
    """Lay ``fig`` out (``tight_layout``, within ``rect`` when given) and save it to ``path``
    (PNG at ``dpi``) unless ``path`` is None; returns ``fig``. Every study figure goes through it."""
    fig.tight_layout(rect=rect)  # rect None: the whole figure
    if path is not None:
        fig.savefig(path, dpi=dpi)
    return fig


def draw_obstacle(ax, obstacle, color: str = "tab:green", alpha: float = 0.6) -> None:
    """Draw a :class:`~tdcr_lib.robots.obstacles.Sphere` or vertical
    :class:`~tdcr_lib.robots.obstacles.Cylinder` to scale on a 3D axis (mm)."""
    from ..robots.obstacles import Cylinder, Sphere

    u, v = np.meshgrid(np.linspace(0, 2 * np.pi, 24), np.linspace(0, np.pi, 12))
    if isinstance(obstacle, Sphere):
        c, r = np.asarray(obstacle.center), obstacle.radius
        x, y, z = c[0] + r * np.cos(u) * np.sin(v), c[1] + r * np.sin(u) * np.sin(v), c[2] + r * np.cos(v)
    elif isinstance(obstacle, Cylinder):
        h = np.linspace(obstacle.z_min, obstacle.z_max, 12)[:, None] * np.ones((1, 24))
        ang = np.linspace(0, 2 * np.pi, 24)[None] * np.ones((12, 1))
        x = obstacle.center_xy[0] + obstacle.radius * np.cos(ang)
        y = obstacle.center_xy[1] + obstacle.radius * np.sin(ang)
        z = h
    else:
        raise TypeError(f"draw_obstacle: a Sphere or a Cylinder, got {type(obstacle).__name__}")
    ax.plot_surface(x * 1e3, y * 1e3, z * 1e3, color=color, alpha=alpha, linewidth=0)


def training_curves(
    runs: Sequence[tuple[str, Mapping]],
    panels: Sequence[tuple[str, str, str | None, tuple | None]],
    *,
    title: str,
    path: str | Path | None = None,
    dpi: int = 150,
):
    """One panel per ``(history key, y label, y scale or None, y limits or None)``, one line per
    ``(label, history)`` in ``runs`` against ``history["iteration"]`` (the first run drawn wide
    and pale, so that a rerun drawn over it shows whether the two agree)."""
    if not runs:
        raise ValueError("training_curves: no runs to draw")
    fig, axes = plt.subplots(1, len(panels), figsize=(4.5 * len(panels), 3.2), squeeze=False)
    for ax, (key, ylabel, scale, ylim) in zip(axes[0], panels):
        for (label, hist), style in zip(runs, _STYLES):
            if key not in hist:
                raise KeyError(f"training_curves: history of {label!r} has no {key!r} (has {sorted(hist)})")
            ax.plot(hist["iteration"], hist[key], label=label, **style)
        if scale:
            ax.set_yscale(scale)
        if ylim:
            ax.set_ylim(*ylim)
        ax.set_xlabel("iteration")
        ax.set_ylabel(ylabel)
    axes[0][0].legend(fontsize=7)
    fig.suptitle(title, fontsize=9)
    return save_figure(fig, path, dpi)


def tracking_panels(
    ev,
    controller: str,
    names: Mapping[str, str],
    *,
    title: str,
    path: str | Path | None = None,
    run: int = 0,
    dpi: int = 150,
):
    """The paper's tracking figure (its Fig. 4): one 3D panel per trajectory of ``ev``, the
    reference as red dots, the backbone every few steps coloured by time (where the run
    recorded shapes), the tip's path in black; each titled with the pooled RMSE per axis."""
    trajs = list(ev.trajectories)
    fig = plt.figure(figsize=(3.25 * len(trajs) + 0.5, 3.9))
    for i, name in enumerate(trajs):
        ax = fig.add_subplot(1, len(trajs), i + 1, projection="3d")
        cell = ev.cell(controller, name)
        r = cell.results[run]
        ax.scatter(*(r.targets[::2] * 1e3).T, color="red", s=4, label="reference")
        if r.shapes is not None:
            n_t = r.shapes.shape[1]
            cols = plt.cm.viridis(np.linspace(0, 1, n_t))
            for t in range(0, n_t, max(1, n_t // 12)):
                ax.plot(*(r.shapes[0, t] * 1e3).T, color=cols[t], lw=1.0, alpha=0.8)
        ax.plot(*(r.tips[0] * 1e3).T, color="black", lw=0.8, label="tip")
        ax.set_xlim(-70, 70)
        ax.set_ylim(-70, 70)
        ax.set_zlim(0, 140)
        ax.set_box_aspect((1, 1, 1))
        for set_label, axis in ((ax.set_xlabel, "x"), (ax.set_ylabel, "y"), (ax.set_zlabel, "z")):
            set_label(f"{axis} (mm)", fontsize=7)
        ax.tick_params(labelsize=6)
        m = cell.pooled
        ax.set_title(
            f"({'abcdefgh'[i]}) {names.get(name, name)}: RMSE {m['rmse_x']:.2f}/{m['rmse_y']:.2f}/{m['rmse_z']:.2f} mm",
            fontsize=8,
        )
    fig.suptitle(title, fontsize=9)
    return save_figure(fig, path, dpi)


def error_over_time(
    ev,
    controllers: Sequence[str],
    trajectory: str,
    dt: float,
    *,
    title: str,
    path: str | Path | None = None,
    run: int = 0,
    dpi: int = 140,
):
    """The Euclidean tip error along one run of ``trajectory`` for each controller (log scale),
    each labelled with its mean RMSE over runs."""
    fig, ax = plt.subplots(figsize=(9, 3.2))
    for c in controllers:
        cell = ev.cell(c, trajectory)
        err = cell.errors[run]
        ax.plot(np.arange(len(err)) * dt, err, lw=1.0, label=f"{c} (mean RMSE {cell.mean_rmse:.2f} mm)")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("tip error (mm)")
    ax.set_yscale("log")
    ax.legend(fontsize=6, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    ax.set_title(title, fontsize=9)
    return save_figure(fig, path, dpi)


def against_period(
    rows: Mapping[str, Sequence[float]],
    periods: Sequence[float],
    *,
    title: str,
    path: str | Path | None = None,
    dpi: int = 140,
):
    """The speed sweep: ``rows[controller] = (mean RMSE per period..., max error per period...)``
    against the trajectory period, faster to the right, both on log scales."""
    k = len(periods)
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.4))
    for c, values in rows.items():
        if len(values) != 2 * k:
            raise ValueError(f"against_period: {c!r} has {len(values)} values, expected {2 * k}")
        axes[0].plot(periods, values[:k], "o-", label=c)
        axes[1].plot(periods, values[k:], "o-", label=c)
    for ax, ylabel in zip(axes, ("mean RMSE over axes (mm)", "max tip error (mm)")):
        ax.set_xlabel("trajectory period (s)")
        ax.set_ylabel(ylabel)
        ax.set_yscale("log")
        ax.invert_xaxis()
        ax.set_xticks(list(periods))
        ax.set_xticklabels([f"{p:.0f}" for p in periods])
    axes[0].legend(fontsize=6)
    fig.suptitle(title, fontsize=9)
    return save_figure(fig, path, dpi)


def against_payload(
    rows: Mapping[str, Sequence[float]],
    masses_g: Sequence[float],
    *,
    title: str,
    path: str | Path | None = None,
    dpi: int = 140,
):
    """Mean RMSE per controller (``rows[controller]``, one value per mass) against the payload."""
    fig, ax = plt.subplots(figsize=(6, 3.2))
    for c, values in rows.items():
        ax.plot(masses_g, values, "o-", label=c)
    ax.set_xlabel("payload on the tip (g), unknown to every controller")
    ax.set_ylabel("mean RMSE over axes (mm)")
    ax.set_ylim(bottom=0)
    ax.legend(fontsize=7)
    ax.set_title(title, fontsize=9)
    return save_figure(fig, path, dpi)


def shape_training(
    runs: Mapping[str, tuple[object, Mapping]],
    prior_mm: float,
    *,
    title: str,
    path: str | Path | None = None,
    dpi: int = 150,
):
    """Notebook 02's training figure: train and validation mean point distance of the
    Shape-NODE (``runs["prior"]``, solid) and the plain neural ODE (``runs["plain"]``, dashed)
    against the iteration, beside the prior alone on the test split (grey)."""
    fig, ax = plt.subplots(figsize=(6.4, 3.6))
    for variant, style, name in (("prior", "-", "Shape-NODE"), ("plain", "--", "plain neural ODE")):
        h = runs[variant][1]
        ax.semilogy(h["iteration"], h["train_loss_mm"], style, color="C0", label=f"{name}: train")
        ax.semilogy(h["iteration"], h["val_mean_dist_mm"], style, color="C1", label=f"{name}: validation")
    ax.axhline(prior_mm, color="gray", lw=1, label="prior alone (test)")
    ax.set_xlabel("iteration")
    ax.set_ylabel("mean point distance (mm)")
    ax.set_title(title)
    ax.legend(fontsize=7)
    return save_figure(fig, path, dpi)


def shape_panels(
    tests: Mapping[int, object],
    models: Mapping[int, object],
    results: Mapping,
    *,
    title: str,
    path: str | Path | None = None,
    n_shapes: int = 5,
    dpi: int = 150,
):
    """The paper's shape figure (its Fig. 3): per robot, ``n_shapes`` test shapes, the truth
    solid, the model's prediction wide and transparent over it, the prior dotted; each panel
    titled with the model's RMSE per axis (``results[(k, "Shape-NODE")]``)."""
    import torch

    from ..learning.shape_training import predict
    from ..rods.prior import prior_shape

    robots = list(tests)
    fig = plt.figure(figsize=(3.25 * len(robots), 3.9))
    colors = plt.cm.viridis(np.linspace(0.05, 0.85, n_shapes))
    for i, k in enumerate(robots):
        ax = fig.add_subplot(1, len(robots), i + 1, projection="3d")
        test = tests[k]
        idx = np.arange(n_shapes)
        truth = test.points[idx] * 1e3
        pred = predict(models[k], test.actions_tensor(idx, dtype=torch.float32)).points.double().numpy() * 1e3
        pri = prior_shape(test.actions_tensor(idx), test.spec).points.numpy() * 1e3
        for j, c in enumerate(colors):
            ax.plot(*truth[j].T, color=c, lw=1.6)
            ax.plot(*pred[j].T, color=c, lw=5, alpha=0.3)
            ax.plot(*pri[j].T, color=c, lw=0.8, ls=":")
        allp = np.concatenate([truth.reshape(-1, 3), pri.reshape(-1, 3)])
        lo, hi = allp.min(0), allp.max(0)
        mid, half = (lo + hi) / 2, (hi - lo).max() / 2 + 2
        ax.set_xlim(mid[0] - half, mid[0] + half)
        ax.set_ylim(mid[1] - half, mid[1] + half)
        ax.set_zlim(mid[2] - half, mid[2] + half)
        ax.set_box_aspect((1, 1, 1))
        for set_label, axis in ((ax.set_xlabel, "x"), (ax.set_ylabel, "y"), (ax.set_zlabel, "z")):
            set_label(f"{axis} (mm)", fontsize=7)
        ax.tick_params(labelsize=6)
        r = results[(k, "Shape-NODE")]
        ax.set_title(
            f"({'abcdefgh'[i]}) {k} segment{'s' if k > 1 else ''}: RMSE "
            f"{r['rmse_x']:.3f}/{r['rmse_y']:.3f}/{r['rmse_z']:.3f} mm",
            fontsize=8,
        )
    fig.suptitle(title, fontsize=9)
    return save_figure(fig, path, dpi)
