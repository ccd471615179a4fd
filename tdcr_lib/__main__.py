"""Command line: ``python -m tdcr_lib {reproduce,data,train,sweep,bench,demo,readme,results}``."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path


def trained_path(out, kind: str, n_segments: int, variant: str | None = None):
    """Where ``train`` writes a model: the shipped file's path, or the same name under
    ``out/models`` for a candidate (``--out``)."""
    from .learning.checkpoint import pretrained_path

    shipped = pretrained_path(kind, n_segments, variant)
    return out / "models" / shipped.name if out else shipped


def train_overrides(cfg, items):
    """``cfg`` (a LabTrainConfig or an ObstacleTrainConfig) with ``KEY=VALUE`` overrides of its
    numeric fields, ``KEY=LO,HI`` of its numeric ranges (``speed_range=0.005,0.07``), or, for the
    obstacle policy, of its ``clearance_far``; a bad key or value is
    an error naming it. ``quasi_static_fraction`` above 0 also gives the policy its plant input
    (``plant_input``), which a mixed plant needs."""
    from dataclasses import fields, replace

    from .control.control_lab import REMOVED_OPTIONS, removed_at
    from .control.control_obstacle import ObstacleTrainConfig, obstacle_policy_config

    numeric = {f.name: type(getattr(cfg, f.name)) for f in fields(cfg) if type(getattr(cfg, f.name)) in (int, float)}
    ranges = {}  # (lo, hi) fields, given as KEY=LO,HI
    for f in fields(cfg):
        v = getattr(cfg, f.name)
        if isinstance(v, tuple) and len(v) == 2 and all(type(x) in (int, float) for x in v):
            ranges[f.name] = type(v[0])
    extra = " or clearance_far" if isinstance(cfg, ObstacleTrainConfig) else ""
    for item in items:
        key, sep, value = item.partition("=")
        if not sep:
            raise SystemExit(f"--set needs KEY=VALUE, got {item!r}")
        try:
            if key == "clearance_far" and extra:
                cfg = replace(cfg, model=obstacle_policy_config(clearance_far=float(value)))
            elif key == "quasi_static_fraction" and float(value) > 0:  # a mixed plant: the policy is told which
                cfg = replace(cfg, model=replace(cfg.model, plant_input=True), quasi_static_fraction=float(value))
            elif key in ("base_law", "base_gain") and getattr(cfg.model, "base_law", "none") != "none":
                from .control.control_node import REMOVED_BASE_LAW, REMOVED_BASE_LAW_AT

                raise SystemExit(
                    f"--set {key}: the residual's law is the backlash inverse at K 0.3; base_law='offset_inverse' "
                    f"{REMOVED_BASE_LAW}; check out {REMOVED_BASE_LAW_AT} to train it"
                )
            elif key in numeric:
                cfg = replace(cfg, **{key: numeric[key](value)})
            elif key in ranges:
                parts = value.split(",")
                if len(parts) != 2:
                    raise SystemExit(f"--set {item}: {key} is a range, give {key}=LO,HI")
                cfg = replace(cfg, **{key: tuple(ranges[key](v) for v in parts)})
            elif key in REMOVED_OPTIONS:
                raise SystemExit(
                    f"--set: {key!r} was removed after commit {removed_at(key)} ({REMOVED_OPTIONS[key][1]}); "
                    f"check out {removed_at(key)} to train with it"
                )
            else:
                raise SystemExit(
                    f"--set: {key!r} is not a numeric field (one of {sorted(numeric)}, or a range KEY=LO,HI: "
                    f"{sorted(ranges)}{extra})"
                )
        except ValueError as exc:
            raise SystemExit(f"--set {item}: {exc}") from exc
    return cfg


def main(argv: list[str] | None = None) -> int:
    from .control.control_lab import ABLATIONS

    parser = argparse.ArgumentParser(prog="python -m tdcr_lib", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)

    rep = sub.add_parser("reproduce", help="run every notebook in order and write figures/ and results.md")
    mode = rep.add_mutually_exclusive_group()
    mode.add_argument(
        "--fast", action="store_true", help="reduced sizes (sets TDCR_FAST=1; output in build/fast/figures)"
    )
    mode.add_argument("--full", action="store_true", help="paper-scale run (the default)")
    rep.add_argument("--only", nargs="+", metavar="NN", help="run only these notebook numbers")
    rep.add_argument(
        "--jobs",
        type=int,
        default=None,
        help="notebooks run at a time, each with cores/jobs threads (default: one per core, at most six); "
        "1 runs them one after another in this process",
    )

    data = sub.add_parser("data", help="generate truth shape datasets (.npz)")
    data.add_argument("--segments", type=int, nargs="+", default=[1, 2, 3, 4])
    data.add_argument("--n", type=int, default=10000, help="samples per dataset")
    data.add_argument("--seed", type=int, default=0)
    data.add_argument("--payload", type=float, nargs="+", default=[0.0], help="tip payload(s) in kg")
    data.add_argument("--points-per-segment", type=int, default=11)
    data.add_argument("--out", type=Path, default=None, help="folder (default data/generated)")

    bench = sub.add_parser("bench", help="run the benchmarks and write figures/benchmarks.md")
    bench.add_argument("--fast", action="store_true", help="fewer repeats")
    bench.add_argument("--only", nargs="+", help="benchmark names")
    bench.add_argument("--out", type=Path, default=None)

    train = sub.add_parser("train", help="train the study's models and write data/models/ (the shipped files)")
    train.add_argument("kind", choices=["shape_node", "control_node", "jacobian_net"])
    train.add_argument(
        "--segments",
        type=int,
        nargs="+",
        default=None,
        help="robots (default: 1-4 for shape_node, 3 for control_node and jacobian_net, as in the paper)",
    )
    train.add_argument(
        "--variants",
        nargs="+",
        default=["prior", "plain"],
        choices=["prior", "plain"],
        help="prior: the Shape-NODE; plain: the neural-ODE ablation",
    )
    train.add_argument(
        "--variant",
        default="paper",
        choices=["paper", "lab", "lab_residual", "obstacle"],
        help="control_node: the paper's policy, the lab rig's (preview, trained through the actuation), "
        "the lab rig's residual policy on the backlash inverse, or the obstacle-aware lab policy "
        "(clearance inputs and term)",
    )
    train.add_argument(
        "--term",
        default="hinge",
        choices=["hinge", "paper", "none"],
        help="control_node --variant obstacle: the clearance term (hinge: ours, written as "
        "control_node_obstacle_<n>seg.pt; paper: the paper's binary term, "
        "control_node_obstacle_paper_<n>seg.pt; none: no term)",
    )
    train.add_argument(
        "--ablation",
        default=None,
        choices=list(ABLATIONS),  # the recipe's rows: a new one is trainable here at once
        help="control_node --variant lab: train an ablation row (one ingredient removed; written as "
        "control_node_lab_<ablation>_<n>seg.pt; its reference row is the shipped lab policy, so train "
        "it at the shipped budget, the default)",
    )
    train.add_argument(
        "--iterations",
        type=int,
        default=None,
        help="default: the paper's 10k (control_node --variant lab: 3000; TDCR_FAST=1: 60; jacobian_net: 20k Adam "
        "steps, TDCR_FAST=1: 500)",
    )
    train.add_argument(
        "--set",
        nargs="+",
        action="extend",  # --set a=1 --set b=2 keeps both (a plain nargs="+" would keep only b=2)
        default=[],
        metavar="KEY=VALUE",
        help="control_node --variant lab | lab_residual | obstacle: override numeric fields of LabTrainConfig or "
        "ObstacleTrainConfig (and the obstacle policy's clearance_far, m), or a range as KEY=LO,HI, e.g. "
        "--set pause_fraction=0.5, --set speed_range=0.005,0.07 or "
        "--set clear_weight=30 contact_weight=1000: how the candidates behind the shipped recipes were "
        "trained (write them elsewhere with --out)",
    )
    train.add_argument("--n-train", type=int, default=20000, help="training samples per robot")
    train.add_argument("--out", type=Path, default=None, help="folder for models/ and eval/ (default data/)")

    sel = sub.add_parser(
        "obstacle-selection",
        help="score obstacle-policy checkpoints on the selection set that picked the shipped recipe",
    )
    sel.add_argument("checkpoints", nargs="+", help="checkpoint files, or 'shipped' for the shipped obstacle policy")

    cand = sub.add_parser(
        "lab-candidates",
        help="score lab-policy checkpoints with notebook 03's seeds (RMSE / max error per trajectory, 5 s, helix)",
    )
    cand.add_argument("checkpoints", nargs="+", help="checkpoint files, or 'shipped' for the shipped lab policy")
    cand.add_argument(
        "--selection",
        action="store_true",
        help="score them against the lab policy's targets on the selection set (seeds no table uses: "
        "what a recipe is chosen on), beside the classical rows tuned on it",
    )
    cand.add_argument(
        "--paper",
        action="store_true",
        help="with --selection: also the paper regime on the selection set's seeds (the paper-regime targets)",
    )
    cand.add_argument(
        "--twin",
        action="store_true",
        help="with --selection: also the twin in the lab regime with the camera in the loop (notebook 05's lab "
        "table) on the selection set's seeds",
    )
    cand.add_argument(
        "--tip-filter",
        action="store_true",
        help="with --twin: every robot behind TipFilter (the tracker's near-face-on frames weighted down), "
        "every row alike",
    )
    cand.add_argument(
        "--twin-seed",
        type=int,
        default=None,
        help="with --twin: the seed of the twin's calibration, tuning and runs (default the twin selection "
        "set's 2000; notebook 05 uses 0)",
    )

    blb = sub.add_parser(
        "backlash-baseline",
        help="the compensated Jacobian with the identified backlash inverted beside the shipped lab policy "
        "(figures/table_lab_backlash.md)",
    )
    blb.add_argument(
        "--robustness",
        action="store_true",
        help="also the payload helix at 0 and 20 g and the band misidentified by 0.5 and 1.5 x "
        "(figures/table_lab_backlash_robustness.md)",
    )

    rsp = sub.add_parser(
        "residual-policy",
        help="the residual lab policy on the backlash inverse beside its law and the lab policy "
        "(figures/table_lab_residual.md)",
    )
    rsp.add_argument(
        "--checkpoint", type=Path, default=None, help="a candidate's checkpoint (default: the shipped lab_residual)"
    )

    sub.add_parser(
        "offset-filter",
        help="the backlash inverse reading its frames through the model (a filtered, optionally gated offset) "
        "beside the residual lab policy, on the selection set, lab and paper regime: figures/table_offset_filter.md",
    )
    jc = sub.add_parser(
        "jacobian-check",
        help="the backlash inverse and the residual lab policy with their law on the Shape-NODE's central "
        "differences and on the fitted Jacobian (the shipped JacobianNet, or --checkpoint), on the selection set "
        "(TDCR_FAST=1: one run a cell, into build/fast/figures)",
    )
    jc.add_argument("--checkpoint", type=Path, default=None, help="a JacobianNet checkpoint (default: the shipped)")
    trl = sub.add_parser(
        "trailing",
        help="the residual lab policy's tip error split along and across the path beside its law's, on the "
        "selection set (unloaded, the helix at 0 and 20 g) and on its training plant: figures/table_trailing.md "
        "(TDCR_FAST=1: one run a cell, 16 plant episodes, into build/fast/figures)",
    )
    trl.add_argument(
        "checkpoints", nargs="*", type=Path, help="residual policy checkpoints (default: the shipped lab_residual)"
    )
    sw = sub.add_parser("sweep", help="run the study's trainings as independent jobs (Ray when installed)")
    sw.add_argument(
        "--jobs",
        nargs="+",
        default=None,
        metavar="PATTERN",
        help="job names or shell patterns (default: the comparison study, notebook 06); "
        "'all' for every training of the study, 'shipped' for those of notebooks 02-04",
    )
    sw.add_argument("--list", action="store_true", help="list the jobs with their state and exit")
    sw.add_argument(
        "--budget",
        default="study",
        choices=["study", "paper"],
        help="the shape comparisons' iteration budget (study: 2000 per shape model; paper: 10k); the policies always "
        "train 3000 iterations through 10k-iteration 3-segment models, the shipped lab policy's budget",
    )
    sw.add_argument("--backend", default="auto", choices=["auto", "ray", "sequential"])
    sw.add_argument("--address", default=None, help="join an existing Ray cluster (ray.init(address=...))")
    sw.add_argument("--parallel", type=int, default=2, help="jobs at a time (Ray)")
    sw.add_argument("--threads", type=int, default=1, help="torch threads per job (Ray)")
    sw.add_argument("--force", action="store_true", help="retrain jobs that are done")
    sw.add_argument("--models", type=Path, default=None, help="checkpoint folder (default data/models)")

    demo = sub.add_parser("demo", help="make the README's animation (figures/demo.gif) from a twin run")
    demo.add_argument("--out", type=Path, default=None, help="GIF path (default figures/demo.gif)")

    rd = sub.add_parser("readme", help="rewrite the README's tables generated from figures/")
    rd.add_argument("--check", action="store_true", help="only report the blocks that differ (exit 1 if any)")

    sub.add_parser("results", help="re-assemble results.md from the notebooks' sections")

    seal = sub.add_parser("seal", help="add the weights' sha256 to checkpoints made before it was recorded")
    seal.add_argument("paths", type=Path, nargs="+")
    seal.add_argument(
        "--shape-model",
        type=Path,
        help="policies only: also record the sha256 of the shape model they were trained through (this file, "
        "checked by its creation time)",
    )

    args = parser.parse_args(argv)
    if args.command == "reproduce":
        from .experiments.runner import ReproduceError, reproduce

        try:
            reproduce(fast=args.fast, only=args.only, jobs=args.jobs)
        except ReproduceError as exc:
            print(f"reproduce failed: {exc}", file=sys.stderr)
            return 1
        return 0
    if args.command == "data":
        from .learning.data import make_dataset
        from .report import repo_root
        from .rods.spec import RobotSpec

        out = args.out or repo_root() / "data" / "generated"
        for k in args.segments:
            spec = RobotSpec.paper(k)
            for payload in args.payload:
                ds = make_dataset(
                    spec, args.n, seed=args.seed, payload=payload, points_per_segment=args.points_per_segment
                )
                path = ds.save(out / f"shapes_{k}seg_{payload * 1e3:g}g_seed{args.seed}_n{args.n}.npz")
                print(f"wrote {path} ({len(ds)} samples, {ds.metadata['redrawn']} redrawn)")
        return 0
    if args.command == "bench":
        from .experiments.bench import run_benchmarks

        if args.fast:
            os.environ.setdefault("TDCR_FAST", "1")
        run_benchmarks(fast=args.fast, only=args.only, out=args.out)
        return 0
    if args.command == "lab-candidates":
        from .experiments.control_study import lab_selection_set, score_lab_candidates
        from .pretrained import load_pretrained
        from .robots.regime import Regime
        from .rods.spec import RobotSpec

        for flag in ("paper", "twin"):
            if getattr(args, flag) and not args.selection:
                raise SystemExit(f"--{flag} scores on the selection set's seeds: give --selection too")
        if (args.tip_filter or args.twin_seed is not None) and not args.twin:
            raise SystemExit("--tip-filter and --twin-seed set the twin's runs: give --twin too")
        shape = load_pretrained("shape_node", n_segments=3)
        score = lab_selection_set if args.selection else score_lab_candidates
        print(score(RobotSpec.paper(3), shape, Regime.lab(), args.checkpoints))
        if args.paper:
            from .experiments.control_study import paper_selection_set

            print(paper_selection_set(RobotSpec.paper(3), shape, args.checkpoints))
        if args.twin:
            import logging

            from .experiments.camera_study import twin_selection_set

            # as notebook 05: the safety layer's holds and rate limits stay in its events, not on the terminal
            logging.getLogger("tdcr_lib.robots.hardware.safety").setLevel(logging.ERROR)
            kw = {} if args.twin_seed is None else {"seed": args.twin_seed}
            print(twin_selection_set(RobotSpec.paper(3), shape, args.checkpoints, tip_filter=args.tip_filter, **kw))
        return 0
    if args.command == "backlash-baseline":
        from .experiments.control_study import run_backlash_baseline

        print(run_backlash_baseline(robustness=args.robustness))
        return 0
    if args.command == "residual-policy":
        from .experiments.control_study import run_residual_study

        print(run_residual_study(checkpoint=args.checkpoint))
        return 0
    if args.command == "obstacle-selection":
        from .experiments.obstacle_study import selection_set
        from .pretrained import load_pretrained
        from .robots.regime import Regime
        from .rods.spec import RobotSpec

        shape = load_pretrained("shape_node", n_segments=3)
        print(selection_set(RobotSpec.paper(3), shape, Regime.lab(), args.checkpoints))
        return 0
    if args.command == "offset-filter":
        from .experiments.control_study import run_offset_filter_study

        print(run_offset_filter_study())
        return 0
    if args.command == "jacobian-check":
        from .experiments.control_study import fitted_jacobian_check
        from .learning.checkpoint import load_checkpoint
        from .pretrained import load_pretrained, model_from_checkpoint
        from .report import fast_mode, figures_dir, git_commit

        shape = load_pretrained("shape_node", n_segments=3)
        if args.checkpoint is None:
            net = load_pretrained("jacobian_net", n_segments=3)
        else:
            net = model_from_checkpoint(load_checkpoint(args.checkpoint, "jacobian_net"), path=args.checkpoint)
        fast = fast_mode()  # TDCR_FAST=1: one run a trajectory and mass (about a fifth of the time)
        n_runs, helix_runs = (1, 1) if fast else (5, 3)
        md = fitted_jacobian_check(shape.spec, shape, net, n_runs=n_runs, helix_runs=helix_runs)
        out = figures_dir() / "table_fitted_jacobian.md"
        out.write_text(
            "# The law and the residual lab policy on a fitted Jacobian (`python -m tdcr_lib jacobian-check`)\n\n"
            f"Lab regime, SimRobot, the selection set's runs (seeds from 1000; {n_runs} a trajectory, {helix_runs} a "
            f"mass on the helix), 10 s period; mean RMSE over axes (mm). JacobianNet: "
            f"{args.checkpoint or 'the shipped one'}; commit `{git_commit()}`.\n\n{md}"
        )
        print(md, f"\nwrote {out}", sep="\n")
        return 0
    if args.command == "trailing":
        from .experiments.control_study import trailing_table
        from .pretrained import load_pretrained, pretrained_path
        from .report import fast_mode, figures_dir, git_commit, repo_root
        from .robots.regime import Regime

        shape = load_pretrained("shape_node", n_segments=3)
        paths = args.checkpoints or [pretrained_path("control_node", n_segments=3, variant="lab_residual")]
        fast = fast_mode()  # TDCR_FAST=1: one run a cell, a small plant
        n_runs, helix_runs = (1, 1) if fast else (5, 3)
        md = trailing_table(
            shape.spec,
            shape,
            Regime.lab(),
            paths,
            n_runs=n_runs,
            n_tune_runs=1 if fast else 3,
            helix_runs=helix_runs,
            plant_episodes=16 if fast else None,
            payload_poses=512 if fast else None,
        )

        def shown(p):  # a path inside the repository as the repository names it
            p = Path(p).resolve()
            return str(p.relative_to(repo_root())) if p.is_relative_to(repo_root()) else str(p)

        out = figures_dir() / "table_trailing.md"
        out.write_text(
            "# Along and across the path: the residual lab policy and its law (`python -m tdcr_lib trailing`)\n\n"
            f"Mean RMSE over axes and the mean along-track error (positive: the tip ahead of the reference, "
            f"negative: trailing it), mm; {n_runs} runs a trajectory, {helix_runs} a mass on the helix. "
            f"Checkpoints: {', '.join(map(shown, paths))}; commit `{git_commit()}`.\n\n{md}"
        )
        print(md, f"\nwrote {out}", sep="\n")
        return 0
    if args.command == "train":
        from dataclasses import replace

        from .learning.shape_training import ShapeTrainConfig, train_study_models

        if args.kind == "jacobian_net":
            from .learning.jacobian_net import JacobianTrainConfig, train_jacobian_net
            from .pretrained import load_pretrained
            from .report import fast_mode

            cfg = JacobianTrainConfig()
            if fast_mode():
                cfg = replace(cfg, n_train=2000, n_val=500, iterations=500, eval_every=100)
            if args.iterations is not None:
                cfg = replace(cfg, iterations=args.iterations)
            for k in args.segments or [3]:
                path = trained_path(args.out, "jacobian_net", k)
                _, m = train_jacobian_net(load_pretrained("shape_node", n_segments=k), cfg, checkpoint=path)
                print(
                    f"{k} seg JacobianNet: held-out relative error median {m['val_median']:.4f}, 95th percentile "
                    f"{m['val_p95']:.4f}, max {m['val_max']:.4f}; {m['seconds_data'] / 60:.1f} min for the "
                    f"Shape-NODE's Jacobians, {m['seconds_total'] / 60:.1f} min in all; wrote {path}",
                    flush=True,
                )
            return 0
        if args.kind == "control_node" and args.variant == "obstacle":
            from .control.control_obstacle import ObstacleTrainConfig, train_obstacle_control_node
            from .pretrained import load_pretrained
            from .report import fast_mode

            cfg = train_overrides(ObstacleTrainConfig(clearance_term=args.term), args.set)
            if fast_mode():
                cfg = replace(cfg, iterations=40, eval_every=20, n_pool=256, n_val=16, payload_poses=512)
            if args.iterations is not None:
                cfg = replace(cfg, iterations=args.iterations)
            if args.set and args.out is None:
                raise SystemExit("--set trains a candidate, not the shipped file: give --out")
            for k in args.segments or [3]:
                variant = "obstacle" + ("" if args.term == "hinge" else f"_{args.term}")
                path = trained_path(args.out, "control_node", k, variant)
                _, hist = train_obstacle_control_node(load_pretrained("shape_node", n_segments=k), cfg, checkpoint=path)
                print(
                    f"{k} seg Control-NODE (obstacle, {args.term}): validation RMSE {hist['val_rmse_mm'][-1]:.3f} mm, "
                    f"least clearance {hist['val_min_clearance_mm'][-1]:.1f} mm (last evaluation), best score "
                    f"{hist['best_val_tip_error_mm']:.3f}, {hist['seconds_total'] / 60:.1f} min, wrote {path}",
                    flush=True,
                )
            return 0
        if args.kind == "control_node" and args.variant in ("lab", "lab_residual"):
            from .control.control_lab import (
                LabTrainConfig,
                ablation_config,
                residual_lab_config,
                train_lab_control_node,
            )
            from .pretrained import load_pretrained
            from .report import fast_mode

            if args.variant == "lab_residual" and args.ablation is not None:
                raise SystemExit("--ablation is a row of the lab recipe (--variant lab), not of lab_residual")
            base = residual_lab_config() if args.variant == "lab_residual" else LabTrainConfig()
            cfg = train_overrides(base if args.ablation is None else ablation_config(args.ablation), args.set)
            if fast_mode():
                cfg = replace(cfg, iterations=60, eval_every=20, n_pool=256, n_val=16, payload_poses=512)
            if args.iterations is not None:
                cfg = replace(cfg, iterations=args.iterations)
            if args.set and args.out is None:
                raise SystemExit("--set trains a candidate, not the shipped file: give --out")
            for k in args.segments or [3]:
                variant = args.variant + (f"_{args.ablation}" if args.ablation else "")
                path = trained_path(args.out, "control_node", k, variant)
                _, hist = train_lab_control_node(load_pretrained("shape_node", n_segments=k), cfg, checkpoint=path)
                print(
                    f"{k} seg Control-NODE ({args.variant}): validation tip RMSE "
                    f"{hist['best_val_tip_error_mm']:.3f} mm, "
                    f"{hist['seconds_total'] / 60:.1f} min, wrote {path}",
                    flush=True,
                )
            return 0
        if args.kind == "control_node":
            from .control.control_node import ControlTrainConfig, train_control_node
            from .pretrained import load_pretrained

            cfg = ControlTrainConfig()
            if args.iterations is not None:
                cfg = replace(cfg, iterations=args.iterations)
            for k in args.segments or [3]:
                path = trained_path(args.out, "control_node", k)
                _, hist = train_control_node(load_pretrained("shape_node", n_segments=k), cfg, checkpoint=path)
                print(
                    f"{k} seg Control-NODE: validation tip error {hist['best_val_tip_error_mm']:.3f} mm, "
                    f"{hist['seconds_total'] / 60:.1f} min, wrote {path}",
                    flush=True,
                )
            return 0
        config = ShapeTrainConfig()
        if args.iterations is not None:
            config = replace(config, iterations=args.iterations)
        train_study_models(
            args.segments or [1, 2, 3, 4], variants=args.variants, n_train=args.n_train, config=config, out=args.out
        )
        return 0
    if args.command == "sweep":
        from .experiments.sweep import (
            all_jobs,
            baseline_jobs,
            comparison_jobs,
            job_is_done,
            run_sweep,
            select_jobs,
            shipped_jobs,
            unique_jobs,
        )
        from .report import fast_mode, repo_root

        fast = fast_mode()
        pats = args.jobs or []
        if pats == ["all"]:
            jobs = (
                all_jobs()
                if args.budget == "study"
                else unique_jobs(shipped_jobs() + comparison_jobs("paper") + baseline_jobs())
            )
        elif pats == ["shipped"]:
            jobs = shipped_jobs()
        else:
            pool = unique_jobs(shipped_jobs() + comparison_jobs(args.budget) + baseline_jobs())
            jobs = select_jobs(pool, pats) if pats else comparison_jobs(args.budget)
        models = args.models or repo_root() / "data" / "models"
        if args.list:
            for job in jobs:
                print(
                    f"{job.name:55s} {job.kind:17s} {job_is_done(job, models, fast)[1]}"
                    + (f"  (needs {', '.join(job.needs)})" if job.needs else "")
                )
            return 0
        try:
            report = run_sweep(
                jobs,
                models=models,
                backend=args.backend,
                parallel=args.parallel,
                threads=args.threads,
                address=args.address,
                fast=fast,
                force=args.force,
            )
        except (RuntimeError, ValueError) as exc:
            print(f"sweep failed: {exc}", file=sys.stderr)
            return 1
        print(report.summary())
        return 0 if report.ok else 1
    if args.command == "readme":
        from .experiments.readme import sync_readme

        stale = sync_readme(check=args.check)
        print(("differ from their files: " if args.check else "rewrote: ") + (", ".join(stale) or "none"))
        return 1 if (args.check and stale) else 0
    if args.command == "demo":
        from .experiments.animation import demo_animation
        from .report import figures_dir

        path = demo_animation(args.out or figures_dir() / "demo.gif")
        print(f"wrote {path} ({path.stat().st_size / 1e6:.2f} MB)")
        return 0
    if args.command == "seal":
        from .learning.checkpoint import CheckpointError, seal_checkpoint, seal_shape_model

        try:
            for path in args.paths:
                print(f"{path}: weights sha256 {seal_checkpoint(path)}")
                if args.shape_model:
                    print(f"{path}: trained through shape model sha256 {seal_shape_model(path, args.shape_model)}")
        except CheckpointError as exc:
            print(f"seal failed: {exc}", file=sys.stderr)
            return 1
        return 0
    if args.command == "results":
        from .report import assemble_results

        print(assemble_results())
        return 0
    return 2


if __name__ == "__main__":
    sys.exit(main())
