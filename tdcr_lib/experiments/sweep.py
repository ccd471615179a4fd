"""The study's trainings as independent jobs, run one after another or through Ray
(``python -m tdcr_lib sweep``).

A :class:`Job` is a name (the checkpoint's file stem under ``data/models``), a kind
(``shape``: a shape model; ``policy``: a lab Control-NODE trained through a shape model;
``control_paper``, ``control_obstacle``: the paper's and the obstacle policies), its
parameters (plain JSON) and the jobs it needs (a policy needs the shape model it trains
through). :func:`shipped_jobs` are the trainings behind the models of notebooks 02-04;
:func:`comparison_jobs` those of the comparison study (notebook 06).

:func:`run_sweep` runs the jobs whose checkpoint is missing or invalid (it does not load,
or it was trained with another config: :func:`job_is_done`), each as soon as the jobs it
needs are done:

* with Ray (``pip install -e ".[cluster]"``), ``parallel`` jobs at a time, each a Ray task
  of one CPU and ``threads`` torch threads, on a local instance (``ray.init()``) or on an
  existing cluster (``address``). A task gets the checkpoints it needs as bytes and
  returns its own, which the driver writes under ``data/models`` (so a task on another
  machine needs neither the repository's files nor a shared disk), with the driver's git
  commit as the provenance (``TDCR_GIT_COMMIT``);
* without Ray, the same jobs one after another in this process.

Shape models train on a GPU when the job has one (Ray gives each shape job an equal share
of the cluster's GPUs); the policies' episode rollouts (small batches, many sequential
steps) train on CPU.

A job that fails is reported by name with its error; the jobs that need it are skipped,
every other job still runs. Re-running the sweep retrains only what is missing or failed.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
import time
import traceback
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from tqdm.auto import tqdm

__all__ = [
    "Job",
    "SweepReport",
    "shipped_jobs",
    "comparison_jobs",
    "all_jobs",
    "select_jobs",
    "unique_jobs",
    "run_sweep",
    "job_is_done",
    "job_train_config",
    "baseline_jobs",
    "shape_job_name",
    "policy_job_name",
    "execute_job",
    "STUDY_SHAPE_ITERATIONS",
    "POLICY_ITERATIONS",
    "TRACKING_SHAPE_ITERATIONS",
    "STUDY_SEEDS",
    "STUDY_MODELS",
    "ray_available",
]

STUDY_SHAPE_ITERATIONS = 2000
"""The comparison study's iteration budget for the shape comparisons (a fifth of the shipped
Shape-NODE's 10k, for time: 4 models x 3 seeds x 3 settings; ``--budget paper`` trains them at
10k)."""
POLICY_ITERATIONS = 3000
"""The budget of every policy of the comparison: the shipped lab policy's (the lab recipe of
notebook 03, 3000 iterations), as the issue asks (the recipe and budget of the project's best
policy), whatever the shape comparisons' budget."""
TRACKING_SHAPE_ITERATIONS = 10_000
"""The budget of the 3-segment shape models the comparison's policies train through: the
shipped Shape-NODE's, so that the policy through the seed-0 Shape-NODE is the shipped lab
policy itself."""
STUDY_SEEDS = (0, 1, 2)
STUDY_MODELS = ("node", "plain", "mlp", "rnn")
"""The shape models of the study: the Shape-NODE, the plain neural ODE, the end-to-end MLP
and the recurrent model."""


@dataclass(frozen=True)
class Job:
    """One training: ``name`` is the checkpoint ``data/models/<name>.pt``."""

    name: str
    kind: str
    params: dict[str, Any] = field(default_factory=dict)
    needs: tuple[str, ...] = ()

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "kind": self.kind, "params": dict(self.params), "needs": list(self.needs)}

    @property
    def digest(self) -> str:
        return hashlib.sha256(json.dumps(self.to_dict(), sort_keys=True).encode()).hexdigest()[:16]


def _shape_variant(model: str, seed: int, region: str) -> str | None:
    parts = [] if model == "node" else [model]
    if region != "full":
        parts.append(region)
    if seed != 0 or region != "full":
        parts.append(f"seed{seed}")
    return "_".join(parts) or None


def shape_job_name(model: str, segments: int, seed: int = 0, region: str = "full", budget: str = "study") -> str:
    """The checkpoint stem of a shape model: ``shape_node[_<model>][_<region>][_seed<k>]_<n>seg``,
    under ``study/`` at the study's budget (``paper``: the shipped names in ``data/models``)."""
    variant = _shape_variant(model, seed, region)
    stem = "shape_node" + (f"_{variant}" if variant else "") + f"_{segments}seg"
    return ("study/" if budget == "study" else "") + stem


def policy_job_name(model: str, seed: int, segments: int = 3) -> str:
    """The checkpoint stem of the lab policy trained through a shape model (at
    :data:`POLICY_ITERATIONS`, through the model at :data:`TRACKING_SHAPE_ITERATIONS`):
    ``control_node_through_<model>_seed<k>_<n>seg``. The policy through the seed-0 Shape-NODE is
    the shipped lab policy (``control_node_lab_<n>seg``): the same job (recipe, seed, 3000
    iterations, through ``shape_node_<n>seg``), so it is trained once and shared."""
    if model == "node" and seed == 0:
        return f"control_node_lab_{segments}seg"
    return f"control_node_through_{model}_seed{seed}_{segments}seg"


def shipped_jobs() -> list[Job]:
    """The trainings behind the models notebooks 02-04 load (``data/models``, the shipped files)."""
    jobs = []
    for k in (1, 2, 3, 4):
        for model in ("node", "plain"):
            jobs.append(
                Job(
                    shape_job_name(model, k, budget="paper"),
                    "shape",
                    {"segments": k, "model": model, "seed": 0, "iterations": 10_000, "region": "full"},
                )
            )
    jobs.append(Job("control_node_3seg", "control_paper", {"segments": 3}, ("shape_node_3seg",)))
    jobs.append(
        Job("control_node_lab_3seg", "policy", {"segments": 3, "seed": 0, "iterations": 3000}, ("shape_node_3seg",))
    )
    from ..control.control_lab import ABLATIONS

    for abl in ABLATIONS:  # at the shipped policy's budget: the shipped policy is their reference row
        jobs.append(
            Job(
                f"control_node_lab_{abl}_3seg",
                "policy",
                {"segments": 3, "seed": 0, "iterations": POLICY_ITERATIONS, "ablation": abl},
                ("shape_node_3seg",),
            )
        )
    for term, stem in (("hinge", "control_node_obstacle_3seg"), ("paper", "control_node_obstacle_paper_3seg")):
        jobs.append(
            Job(stem, "control_obstacle", {"segments": 3, "term": term}, ("shape_node_3seg", "control_node_lab_3seg"))
        )
    return jobs


def comparison_jobs(
    budget: str = "study", seeds: Iterable[int] = STUDY_SEEDS, models: Iterable[str] = STUDY_MODELS
) -> list[Job]:
    """The comparison study (notebook 06), seed-major (a partial sweep holds whole seeds):

    * its **tracking arm**, per seed: each 3-segment shape model at
      :data:`TRACKING_SHAPE_ITERATIONS` (the shipped names in ``data/models``; seed 0's are the
      shipped models) and a lab policy through it at :data:`POLICY_ITERATIONS` (policy seed = its
      model's seed), whatever ``budget``;
    * its **shape comparisons** at ``budget`` (``study``: :data:`STUDY_SHAPE_ITERATIONS`, under
      ``study/``; ``paper``: 10k): every shape model x seed on the 3- and 4-segment robots' full
      action box and on the inner 70 % of the 3-segment robot's. At ``paper`` the 3-segment
      full-box models are the tracking arm's, listed once."""
    if budget not in ("study", "paper"):
        raise ValueError(f"budget must be 'study' or 'paper', got {budget!r}")
    shape_its = STUDY_SHAPE_ITERATIONS if budget == "study" else 10_000
    jobs = []
    seeds, models = list(seeds), list(models)
    for seed in seeds:
        for model in models:
            jobs.append(
                Job(
                    shape_job_name(model, 3, seed, "full", "paper"),
                    "shape",
                    {
                        "segments": 3,
                        "model": model,
                        "seed": seed,
                        "iterations": TRACKING_SHAPE_ITERATIONS,
                        "region": "full",
                    },
                )
            )
        for model in models:
            jobs.append(
                Job(
                    policy_job_name(model, seed, 3),
                    "policy",
                    {"segments": 3, "seed": seed, "iterations": POLICY_ITERATIONS},
                    (shape_job_name(model, 3, seed, "full", "paper"),),
                )
            )
        for k, region in ((3, "full"), (4, "full"), (3, "inner")):
            for model in models:
                jobs.append(
                    Job(
                        shape_job_name(model, k, seed, region, budget),
                        "shape",
                        {"segments": k, "model": model, "seed": seed, "iterations": shape_its, "region": region},
                    )
                )
    return unique_jobs(jobs)


def unique_jobs(jobs: Iterable[Job]) -> list[Job]:
    """``jobs`` in order with each name once: a job listed twice (the shipped Shape-NODE is in
    the shipped jobs and in the comparison's tracking arm) is one training, and must be the
    same job both times (else a :class:`ValueError` names it)."""
    out: dict[str, Job] = {}
    for job in jobs:
        seen = out.setdefault(job.name, job)
        if seen.to_dict() != job.to_dict():
            raise ValueError(f"job {job.name!r} listed twice with different parameters: {seen} and {job}")
    return list(out.values())


def baseline_jobs() -> list[Job]:
    """The end-to-end and recurrent models at the shipped Shape-NODE's budget (10k, seed 0),
    3 and 4 segments: ``load_pretrained("shape_node", n_segments=k, variant="mlp" | "rnn")``."""
    return [
        Job(
            shape_job_name(model, k, budget="paper"),
            "shape",
            {"segments": k, "model": model, "seed": 0, "iterations": 10_000, "region": "full"},
        )
        for k in (3, 4)
        for model in ("mlp", "rnn")
    ]


def all_jobs() -> list[Job]:
    """Every training of the study, in the order a full sweep runs them."""
    return unique_jobs(shipped_jobs() + comparison_jobs() + baseline_jobs())


def select_jobs(jobs: list[Job], patterns: Iterable[str] | None) -> list[Job]:
    """The jobs whose name matches any of the shell ``patterns`` (all for ``None``)."""
    import fnmatch

    if not patterns:
        return list(jobs)
    patterns = list(patterns)
    picked = [j for j in jobs if any(fnmatch.fnmatch(j.name, p) for p in patterns)]
    if not picked:
        raise ValueError(f"no job matches {patterns}; `python -m tdcr_lib sweep --list` names them")
    return picked


# ---------------------------------------------------------------------------- configs
REGIONS = {"full": 1.0, "inner": 0.7}


def job_train_config(job: Job, fast: bool = False):
    """The training config ``job`` trains with (``fast``: TDCR_FAST's sizes)."""
    p = job.params
    if job.kind == "shape":
        from ..learning.shape_baselines import ShapeMLPConfig, ShapeRNNConfig
        from ..learning.shape_training import ShapeTrainConfig

        cfg = ShapeTrainConfig(
            iterations=int(p["iterations"]), seed=int(p["seed"]), train_region=REGIONS[p.get("region", "full")]
        )
        model = p["model"]
        if model == "plain":
            cfg = replace(cfg, model=replace(cfg.model, prior=False))
        elif model == "mlp":
            cfg = replace(cfg, model=ShapeMLPConfig())
        elif model == "rnn":
            cfg = replace(cfg, model=ShapeRNNConfig())
        elif model != "node":
            raise ValueError(f"job {job.name}: unknown shape model {model!r}")
        if fast:
            cfg = replace(cfg, iterations=min(cfg.iterations, 20), eval_every=10, n_val=64, batch_size=64)
        return cfg
    if job.kind == "policy":
        from ..control.control_lab import ablation_config

        cfg = replace(ablation_config(p.get("ablation", "none")), iterations=int(p["iterations"]), seed=int(p["seed"]))
        if fast:
            cfg = replace(
                cfg,
                iterations=min(cfg.iterations, 6),
                eval_every=3,
                n_pool=64,
                n_val=8,
                batch_size=16,
                payload_poses=64,
            )
        return cfg
    if job.kind == "control_paper":
        from ..control.control_node import ControlTrainConfig

        cfg = ControlTrainConfig()
        return replace(cfg, iterations=min(cfg.iterations, 6)) if fast else cfg
    if job.kind == "control_obstacle":
        from ..control.control_obstacle import ObstacleTrainConfig

        cfg = ObstacleTrainConfig(clearance_term=p.get("term", "hinge"))
        if fast:
            cfg = replace(cfg, iterations=6, eval_every=3, n_pool=64, n_val=8, batch_size=16)
        return cfg
    raise ValueError(f"job {job.name}: unknown kind {job.kind!r}")


def _plain(value):
    """JSON-normal form (tuples as lists) for comparing configs."""
    return json.loads(json.dumps(value))


def _matches(want: dict, have: dict, defaults: dict) -> bool:
    """``have`` (a checkpoint's train config) says what ``want`` says; a key it lacks (a
    field added after it was trained) must hold its default in ``want``."""
    for key, value in want.items():
        if key in have:
            if isinstance(value, dict) and isinstance(have[key], dict):
                if not _matches(value, have[key], defaults.get(key, {}) if isinstance(defaults.get(key), dict) else {}):
                    return False
            elif value != have[key]:
                return False
        elif key not in defaults or defaults[key] != value:
            return False
    return True


AS_ADDED = {"pause_fraction": 0.0, "pause_steps": [3, 10]}
"""Training-config fields added after shipped checkpoints were trained, each with the value it
was added at (what a checkpoint recorded without it trained with). A record that lacks one
matches only that value, so changing such a field's default makes the older checkpoints stale
instead of silently done."""


def _default_dict(cfg) -> dict:
    """What a checkpoint that lacks a field of ``cfg`` trained with: the field's default, or for
    a field of :data:`AS_ADDED` the value it was added at; a plain dict (the model config's too)."""
    out = _plain(type(cfg)().to_dict())
    out.update({k: v for k, v in AS_ADDED.items() if k in out})
    out["model"] = _plain(type(cfg.model)().to_dict())
    return out


_NEED_DIGESTS = (
    ("shape_model_sha256", "shape_node", "the model it trains through", "trained through another version of"),
    ("init_policy_sha256", None, "the policy it starts from", "fine-tuned from another version of"),
)
"""For a job's needs in order (the shape model a policy trains through, then the policy a
fine-tuned one starts from): the checkpoint key holding the need's ``weights_sha256``, the key
of the need's creation time in checkpoints recorded before that digest (None: nothing to
compare), and the words of the reasons a job is not done."""


def _unread_fields(job: Job) -> tuple[str, ...]:
    """Training-config fields ``job``'s training does not read: the hinge's own for an obstacle
    policy trained with the paper's term or none (:data:`~tdcr_lib.control.control_obstacle.HINGE_FIELDS`)."""
    if job.kind == "control_obstacle" and job.params.get("term", "hinge") != "hinge":
        from ..control.control_obstacle import HINGE_FIELDS

        return HINGE_FIELDS
    return ()


def _removed_options(job: Job, have: dict) -> dict:
    """The options of a lab or obstacle policy's recorded train config that were removed
    (:data:`~tdcr_lib.control.control_lab.REMOVED_OPTIONS`) and not at their no-op value: such a
    checkpoint trained another recipe than any config can ask for now."""
    if job.kind not in ("policy", "control_obstacle"):  # the lab recipe and the obstacle policy built on it
        return {}
    from ..control.control_lab import REMOVED_OPTIONS

    return {
        k: have[k] for k, (noop, _) in REMOVED_OPTIONS.items() if k in have and noop is not None and have[k] != noop
    }


def job_is_done(job: Job, models: Path, fast: bool = False) -> tuple[bool, str]:
    """Whether ``models/<job.name>.pt`` is a valid checkpoint of this job; and why not."""
    from ..learning.checkpoint import CheckpointError, load_checkpoint

    path = Path(models) / f"{job.name}.pt"
    if not path.is_file():
        return False, "no checkpoint"
    try:
        record = load_checkpoint(path)
    except CheckpointError as exc:
        return False, f"invalid checkpoint ({exc})"
    try:
        cfg = job_train_config(job, fast)
    except (KeyError, TypeError, ValueError) as exc:  # a bad job: run_sweep reports it when it fails
        return False, f"bad job ({type(exc).__name__}: {exc})"
    want, have, defaults = _plain(cfg.to_dict()), _plain(record.get("train_config", {})), _default_dict(cfg)
    for key in _unread_fields(job):  # fields this job's training never reads do not make it stale
        for d in (want, have, defaults):
            d.pop(key, None)
    if not _matches(want, have, defaults):
        return False, "trained with another config"
    removed = _removed_options(job, have)
    if removed:
        key, value = next(iter(removed.items()))
        return False, f"trained with the removed option {key}={value!r}"
    # a policy is stale when a checkpoint it was made from has changed since (:data:`_NEED_DIGESTS`)
    for name, (key, legacy, role, stale) in zip(job.needs, _NEED_DIGESTS):
        if key not in record and legacy is None:  # recorded before the digest was, nothing to compare
            continue
        try:
            used = load_checkpoint(Path(models) / f"{name}.pt")
        except CheckpointError:
            return False, f"{role} ({name}) is missing or invalid"
        if key in record:
            same = record[key] == used.get("weights_sha256")
        else:  # recorded before the digest was: the need's creation time
            same = record.get(legacy) == used.get("created")
        if not same:
            return False, f"{stale} {name}"
    return True, "done"


# ---------------------------------------------------------------------------- running one job
def _load_bytes(blob: bytes, name: str):
    from ..learning.checkpoint import load_checkpoint
    from ..pretrained import model_from_checkpoint

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "need.pt"
        path.write_bytes(blob)
        return model_from_checkpoint(load_checkpoint(path), path=path)


def execute_job(
    job_dict: dict[str, Any],
    needs: dict[str, bytes],
    *,
    threads: int | None = None,
    fast: bool = False,
    commit: str | None = None,
    data_cache: str | None = None,
) -> bytes:
    """Train one job (a :meth:`Job.to_dict`) and return its checkpoint file's bytes.
    ``needs`` holds the checkpoints of the jobs it needs, by name. Runs anywhere: in this
    process or as a Ray task on another machine."""
    import torch

    job = Job(job_dict["name"], job_dict["kind"], job_dict["params"], tuple(job_dict["needs"]))
    if threads:
        torch.set_num_threads(int(threads))
    if commit:
        os.environ["TDCR_GIT_COMMIT"] = commit
    cfg = job_train_config(job, fast)
    p = job.params
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "job.pt"
        if job.kind == "shape":
            from ..learning.shape_training import DATASET_SEED, study_dataset, train_shape_node
            from ..rods.spec import RobotSpec

            k = int(p["segments"])
            n_train = int(p.get("n_train", 512 if fast else 20_000))
            ds = study_dataset(k, n_train + cfg.n_val + cfg.n_test, DATASET_SEED, progress=False, folder=data_cache)
            device = "cuda" if torch.cuda.is_available() else "cpu"  # a GPU the job was given
            train_shape_node(
                RobotSpec.paper(k), ds, cfg, progress=False, checkpoint=out, commit=commit or None, device=device
            )
        else:
            shape = _load_bytes(needs[job.needs[0]], job.needs[0])
            if job.kind == "policy":
                from ..control.control_lab import train_lab_control_node

                train_lab_control_node(shape, cfg, progress=False, checkpoint=out)
            elif job.kind == "control_paper":
                from ..control.control_node import train_control_node

                train_control_node(shape, cfg, progress=False, checkpoint=out)
            elif job.kind == "control_obstacle":
                from ..control.control_obstacle import train_obstacle_control_node

                lab = _load_bytes(needs[job.needs[1]], job.needs[1])
                train_obstacle_control_node(shape, cfg, progress=False, checkpoint=out, init_policy=lab)
        return out.read_bytes()


# ---------------------------------------------------------------------------- the sweep
@dataclass
class SweepReport:
    """What :func:`run_sweep` did: job names by outcome, errors by name, seconds per job."""

    done: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    failed: dict[str, str] = field(default_factory=dict)
    blocked: list[str] = field(default_factory=list)
    seconds: dict[str, float] = field(default_factory=dict)
    wall_s: float = 0.0
    backend: str = "sequential"

    @property
    def ok(self) -> bool:
        return not self.failed and not self.blocked

    def summary(self) -> str:
        lines = [
            f"sweep ({self.backend}): {len(self.done)} trained, {len(self.skipped)} already done, "
            f"{len(self.failed)} failed, {len(self.blocked)} not run (a job they need failed), "
            f"{self.wall_s / 60:.1f} min"
        ]
        lines += [
            f"  FAILED {name}: {err.strip().splitlines()[-1] if err.strip() else err}"
            for name, err in self.failed.items()
        ]
        lines += [f"  not run {name}" for name in self.blocked]
        return "\n".join(lines)


def ray_available() -> bool:
    try:
        import ray  # noqa: F401
    except ImportError:
        return False
    return True


def _write(models: Path, name: str, blob: bytes) -> Path:
    from ..learning.checkpoint import load_checkpoint

    path = models / f"{name}.pt"
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")
    tmp.write_bytes(blob)
    try:
        load_checkpoint(tmp)
    except Exception:
        tmp.unlink(missing_ok=True)
        raise
    tmp.replace(path)
    return path


def run_sweep(
    jobs: list[Job],
    *,
    models: str | Path | None = None,
    backend: str = "auto",
    parallel: int = 2,
    threads: int = 1,
    address: str | None = None,
    fast: bool = False,
    force: bool = False,
    progress: bool = True,
    data_cache: str | Path | None = None,
    log: Callable[[str], None] = print,
) -> SweepReport:
    """Run ``jobs`` (module doc). ``backend``: ``ray``, ``sequential`` or ``auto`` (Ray when
    it is installed). ``models``: where checkpoints are read and written (default
    ``data/models``). A job that needs a checkpoint not among ``jobs`` reads it from
    ``models``. ``force`` retrains jobs that are done."""
    from ..report import git_commit, repo_root

    models = Path(models) if models is not None else repo_root() / "data" / "models"
    models.mkdir(parents=True, exist_ok=True)
    if backend == "auto":
        backend = "ray" if ray_available() else "sequential"
    if backend not in ("ray", "sequential"):
        raise ValueError(f"backend must be 'ray', 'sequential' or 'auto', got {backend!r}")
    if backend == "ray" and not ray_available():
        raise RuntimeError('the ray backend needs Ray: pip install -e ".[cluster]"')
    if parallel < 1 or threads < 1:
        raise ValueError(f"parallel and threads must be at least 1, got {parallel}, {threads}")
    names = [j.name for j in jobs]
    if len(set(names)) != len(names):
        raise ValueError(f"job names repeat: {sorted({n for n in names if names.count(n) > 1})}")
    report = SweepReport(backend=backend)
    commit = git_commit()
    if commit.endswith("-dirty"):
        log(f"warning: the tree is dirty ({commit}); the checkpoints will record it")
    pending: dict[str, Job] = {}
    for job in jobs:
        done, why = (False, "forced") if force else job_is_done(job, models, fast)
        if done:
            report.skipped.append(job.name)
        else:
            pending[job.name] = job
            log(f"to train: {job.name} ({why})")
    grew = True
    while grew:  # a job whose need is retrained is retrained after it
        grew = False
        for job in jobs:
            if job.name not in pending and any(n in pending for n in job.needs):
                pending[job.name] = job
                report.skipped.remove(job.name)
                log(f"to train: {job.name} (a job it needs is retrained)")
                grew = True
    pending = {j.name: pending[j.name] for j in jobs if j.name in pending}  # in the jobs' order
    ready_blob = lambda name: (models / f"{name}.pt").read_bytes()  # noqa: E731
    t0 = time.perf_counter()
    bar = tqdm(total=len(pending), desc=f"sweep ({backend})", disable=not progress)

    def runnable() -> list[Job]:
        out = []
        for job in list(pending.values()):
            if any(n in report.failed or n in report.blocked for n in job.needs):
                report.blocked.append(job.name)
                pending.pop(job.name)
                bar.update()
            elif all(n not in pending and n not in running for n in job.needs):
                out.append(job)
        return out

    def finish(name: str, started: float, blob: bytes | None, err: str | None) -> None:
        report.seconds[name] = time.perf_counter() - started
        if err is None:
            try:
                _write(models, name, blob)
                report.done.append(name)
                log(f"done: {name} ({report.seconds[name] / 60:.1f} min)")
            except Exception as exc:  # a returned file that does not load is a failure of that job
                err = f"{type(exc).__name__}: {exc}"
        if err is not None:
            report.failed[name] = err
            log(f"FAILED: {name}: {err.strip().splitlines()[-1] if err.strip() else err}")
        bar.update()

    running: dict[str, Any] = {}
    cache = None if data_cache is None else str(data_cache)
    if backend == "sequential":
        while pending:
            batch = runnable()
            if not batch:
                break
            job = batch[0]
            pending.pop(job.name)
            started = time.perf_counter()
            try:
                blob = execute_job(
                    job.to_dict(),
                    {n: ready_blob(n) for n in job.needs},
                    threads=None,
                    fast=fast,
                    commit=commit,
                    data_cache=cache,
                )
                finish(job.name, started, blob, None)
            except Exception:
                finish(job.name, started, None, traceback.format_exc())
    else:
        import ray

        started_here = not ray.is_initialized()
        if started_here:
            env = {
                "env_vars": {
                    "OMP_NUM_THREADS": str(threads),
                    "MKL_NUM_THREADS": str(threads),
                    "NUMBA_NUM_THREADS": str(threads),
                    "TDCR_FAST": "1" if fast else "0",
                }
            }
            if address:
                ray.init(address=address, runtime_env=env, log_to_driver=False)
            else:
                ray.init(num_cpus=parallel, runtime_env=env, include_dashboard=False, log_to_driver=False)
        gpus = float(ray.cluster_resources().get("GPU", 0.0))
        share = min(1.0, gpus / parallel) if gpus else 0.0  # shape trainings share the cluster's GPUs
        shape_task = ray.remote(num_cpus=1, num_gpus=share, max_retries=0)(execute_job)
        task = ray.remote(num_cpus=1, max_retries=0)(execute_job)  # the policies' rollouts run on CPU
        try:
            refs: dict[Any, tuple[str, float]] = {}
            while pending or refs:
                for job in runnable():
                    if len(refs) >= parallel:
                        break
                    pending.pop(job.name)
                    ref = (shape_task if job.kind == "shape" else task).remote(
                        job.to_dict(),
                        {n: ready_blob(n) for n in job.needs},
                        threads=threads,
                        fast=fast,
                        commit=commit,
                        data_cache=cache,
                    )
                    refs[ref] = (job.name, time.perf_counter())
                    running[job.name] = ref
                if not refs:
                    break
                finished, _ = ray.wait(list(refs), num_returns=1)
                for ref in finished:
                    name, started = refs.pop(ref)
                    running.pop(name, None)
                    try:
                        finish(name, started, ray.get(ref), None)
                    except Exception as exc:
                        finish(name, started, None, f"{type(exc).__name__}: {exc}")
        finally:
            if started_here:
                ray.shutdown()
    for name in list(pending):  # needs outside the sweep that never became available
        report.blocked.append(name)
    bar.close()
    report.wall_s = time.perf_counter() - t0
    return report
