"""The study's trainings as jobs: the job lists, skipping valid checkpoints, failures by
name, the sequential fallback and a two-job sweep on a local Ray instance."""

from dataclasses import replace

import pytest

from tdcr_lib.experiments.sweep import (
    Job,
    all_jobs,
    comparison_jobs,
    job_is_done,
    job_train_config,
    run_sweep,
    select_jobs,
    shipped_jobs,
)
from tdcr_lib.learning.checkpoint import load_checkpoint
from tdcr_lib.report import repo_root

SHAPE = Job(
    "study/shape_node_mlp_3seg",
    "shape",
    {"segments": 3, "model": "mlp", "seed": 0, "iterations": 2000, "region": "full"},
)
TRACK_SHAPE = Job(
    "shape_node_mlp_seed1_3seg",
    "shape",
    {"segments": 3, "model": "mlp", "seed": 1, "iterations": 10_000, "region": "full"},
)
TRACK_POLICY = Job(
    "control_node_through_mlp_seed1_3seg", "policy", {"segments": 3, "seed": 1, "iterations": 3000}, (TRACK_SHAPE.name,)
)
POLICY = Job(
    "test/control_node_through_mlp_3seg", "policy", {"segments": 3, "seed": 0, "iterations": 400}, (SHAPE.name,)
)
"""A policy trained through ``SHAPE`` (the sweep's runs below; not a job of the study)."""


def test_job_lists():
    names = [j.name for j in all_jobs()]
    assert len(names) == len(set(names))
    jobs = comparison_jobs()
    # the shape comparisons (4 models x 3 seeds x 3 settings) and the tracking arm (4 x 3 models at 10k, a policy each)
    assert sum(j.kind == "shape" for j in jobs) == 4 * 3 * 3 + 4 * 3 and sum(j.kind == "policy" for j in jobs) == 4 * 3
    by_name = {j.name: j for j in jobs}
    for job in jobs:  # every need is a job of the list, listed before it
        for need in job.needs:
            assert need in by_name and names.index(need) < names.index(job.name)
    assert SHAPE in jobs and TRACK_SHAPE in jobs and TRACK_POLICY in jobs
    assert [j.name for j in select_jobs(jobs, ["control_node_through_*_seed2_3seg"])] == [
        f"control_node_through_{m}_seed2_3seg" for m in ("node", "plain", "mlp", "rnn")
    ]
    assert all(j.params["iterations"] == 3000 for j in jobs if j.kind == "policy")
    assert all(by_name[j.needs[0]].params["iterations"] == 10_000 for j in jobs if j.kind == "policy")
    # at --budget paper the 3-segment full-box shape models are the tracking arm's, listed once
    paper = comparison_jobs("paper")
    assert len(paper) == len({j.name for j in paper}) == 4 * 3 * 3 + 4 * 3
    with pytest.raises(ValueError, match="no job matches"):
        select_jobs(jobs, ["nothing*"])
    assert job_train_config(by_name["study/shape_node_plain_inner_seed1_3seg"]).train_region == 0.7
    assert job_train_config(by_name["study/shape_node_plain_inner_seed1_3seg"]).model.prior is False


def test_the_policy_through_the_seed0_shape_node_is_the_shipped_lab_policy():
    from tdcr_lib.experiments.comparison_study import tracking_jobs
    from tdcr_lib.experiments.sweep import policy_job_name, unique_jobs

    assert policy_job_name("node", 0, 3) == "control_node_lab_3seg"
    assert policy_job_name("node", 1, 3) == "control_node_through_node_seed1_3seg"
    assert policy_job_name("rnn", 0, 3) == "control_node_through_rnn_seed0_3seg"
    shipped = {j.name: j for j in shipped_jobs()}
    paper = {j.name: j for j in comparison_jobs("paper")}
    both = shipped.keys() & paper.keys()  # a job in both lists is one job: the same training, run once
    assert {"control_node_lab_3seg", "shape_node_3seg", "shape_node_plain_4seg"} <= both
    assert all(paper[n].to_dict() == shipped[n].to_dict() for n in both)
    study = {j.name: j for j in comparison_jobs()}
    both = shipped.keys() & study.keys()
    assert both == {"control_node_lab_3seg", "shape_node_3seg", "shape_node_plain_3seg"}
    assert all(study[n].to_dict() == shipped[n].to_dict() for n in both)
    full = tracking_jobs()
    assert [j.name for j in full if j.kind == "policy"] == [
        "control_node_lab_3seg",
        *(f"control_node_through_{m}_seed0_3seg" for m in ("plain", "mlp", "rnn")),
        *(f"control_node_through_{m}_seed{s}_3seg" for s in (1, 2) for m in ("node", "plain", "mlp", "rnn")),
    ]
    assert {n for j in full for n in j.needs} <= {j.name for j in full}
    assert all(j.params["iterations"] == (3000 if j.kind == "policy" else 10_000) for j in full)
    # a job listed twice is one training, and must be the same job both times
    assert unique_jobs([SHAPE, TRACK_POLICY, SHAPE]) == [SHAPE, TRACK_POLICY]
    with pytest.raises(ValueError, match="listed twice with different parameters"):
        unique_jobs([SHAPE, Job(SHAPE.name, "shape", {**SHAPE.params, "seed": 5})])


def test_shipped_checkpoints_are_the_shipped_jobs():
    models = repo_root() / "data" / "models"
    from tdcr_lib.experiments.comparison_study import tracking_jobs

    for job in shipped_jobs() + tracking_jobs():  # and notebook 06's policies and the models they train through
        done, why = job_is_done(job, models)
        assert done, f"{job.name}: {why}"
    changed = replace(shipped_jobs()[0], params={**shipped_jobs()[0].params, "iterations": 123})
    assert job_is_done(changed, models) == (False, "trained with another config")
    assert job_is_done(Job("shape_node_9seg", "shape", SHAPE.params), models) == (False, "no checkpoint")


def test_sequential_failure_is_named_and_blocks_only_its_dependents(tmp_path):
    bad = Job("bad_shape", "shape", {**SHAPE.params, "model": "cnn"})
    child = Job("child", "policy", POLICY.params, ("bad_shape",))
    report = run_sweep(
        [bad, child, SHAPE],
        models=tmp_path / "models",
        backend="sequential",
        fast=True,
        data_cache=tmp_path / "gen",
        progress=False,
        log=lambda s: None,
    )
    assert list(report.failed) == ["bad_shape"] and "unknown shape model 'cnn'" in report.failed["bad_shape"]
    assert report.blocked == ["child"] and report.done == [SHAPE.name]
    assert not report.ok and "FAILED bad_shape" in report.summary()
    corrupt = tmp_path / "models" / f"{SHAPE.name}.pt"
    corrupt.write_bytes(corrupt.read_bytes()[:-100])  # a damaged checkpoint is retrained
    assert job_is_done(SHAPE, tmp_path / "models", fast=True)[1].startswith("invalid checkpoint")


def test_two_jobs_on_a_local_ray_instance(tmp_path):
    pytest.importorskip("ray")
    models = tmp_path / "models"
    report = run_sweep(
        [SHAPE, POLICY],
        models=models,
        backend="ray",
        parallel=2,
        threads=1,
        fast=True,
        data_cache=tmp_path / "gen",
        progress=False,
        log=lambda s: None,
    )
    assert report.ok and report.done == [SHAPE.name, POLICY.name], report.summary()
    shape_rec = load_checkpoint(models / f"{SHAPE.name}.pt", "shape_node")
    policy_rec = load_checkpoint(models / f"{POLICY.name}.pt", "control_node")
    assert shape_rec["model_config"]["architecture"] == "mlp"
    assert policy_rec["git_commit"] == shape_rec["git_commit"]  # the driver's commit, told to the workers
    assert policy_rec["train_config"]["seed"] == 0
    again = run_sweep([SHAPE, POLICY], models=models, backend="ray", fast=True, progress=False, log=lambda s: None)
    assert again.skipped == [SHAPE.name, POLICY.name] and not again.done


def test_a_policy_is_retrained_after_its_shape_model(tmp_path):
    kw = dict(
        models=tmp_path / "models",
        backend="sequential",
        fast=True,
        data_cache=tmp_path / "gen",
        progress=False,
        log=lambda s: None,
    )
    first = run_sweep([SHAPE, POLICY], **kw)
    assert first.done == [SHAPE.name, POLICY.name]
    changed = Job(SHAPE.name, "shape", {**SHAPE.params, "seed": 1})
    assert job_is_done(changed, tmp_path / "models", fast=True) == (False, "trained with another config")
    other = Job("study/shape_node_mlp_4seg", "shape", {**SHAPE.params, "segments": 4})
    again = run_sweep([changed, POLICY, other], **kw)
    assert again.done == [SHAPE.name, POLICY.name, other.name] and not again.skipped  # the policy in its place
    assert job_is_done(POLICY, tmp_path / "models", fast=True) == (True, "done")
    rec = load_checkpoint(tmp_path / "models" / f"{POLICY.name}.pt")
    assert rec["shape_model_sha256"] == load_checkpoint(tmp_path / "models" / f"{SHAPE.name}.pt")["weights_sha256"]


def test_an_obstacle_policy_is_stale_when_the_policy_it_starts_from_changed(tmp_path):
    import shutil

    import torch

    src = repo_root() / "data" / "models"
    job = next(j for j in shipped_jobs() if j.name == "control_node_obstacle_3seg")
    for name in (job.name, *job.needs):
        shutil.copy(src / f"{name}.pt", tmp_path / f"{name}.pt")
    lab = load_checkpoint(tmp_path / "control_node_lab_3seg.pt")
    record = torch.load(tmp_path / f"{job.name}.pt", weights_only=True)
    for start, expected in (
        (lab["weights_sha256"], (True, "done")),
        ("0" * 64, (False, "fine-tuned from another version of control_node_lab_3seg")),
    ):
        torch.save({**record, "init_policy_sha256": start}, tmp_path / f"{job.name}.pt")
        assert job_is_done(job, tmp_path) == expected
    (tmp_path / "control_node_lab_3seg.pt").write_bytes(b"not a checkpoint")
    assert job_is_done(job, tmp_path) == (
        False,
        "the policy it starts from (control_node_lab_3seg) is missing or invalid",
    )


def test_a_changed_default_makes_checkpoints_without_the_field_stale():
    """A checkpoint recorded before a field existed trained with the value the field was added
    at (``AS_ADDED``), not with whatever its default is today: the shipped recipe's
    ``pause_fraction`` is 0.3, so a lab policy recorded before the field (the recipe without
    pauses) is not done, and it matches the recipe with the field at its added value."""
    from tdcr_lib.control.control_lab import LabTrainConfig
    from tdcr_lib.experiments.sweep import AS_ADDED, _default_dict, _matches, _plain

    assert LabTrainConfig().pause_fraction == 0.3 and AS_ADDED["pause_fraction"] == 0.0
    record = _plain(LabTrainConfig(pause_fraction=0.0).to_dict())
    del record["pause_fraction"], record["pause_steps"]  # recorded before the pauses existed
    today = LabTrainConfig()
    assert not _matches(_plain(today.to_dict()), record, _default_dict(today))
    old = LabTrainConfig(pause_fraction=0.0)
    assert _matches(_plain(old.to_dict()), record, _default_dict(old))


def test_a_removed_option_away_from_its_no_op_makes_a_checkpoint_stale(tmp_path):
    """The shipped lab policy records the removed options (``REMOVED_OPTIONS``) at their no-op
    values and is done; the same record with one of them at another value trained a recipe no
    config can ask for now, and is not."""
    import shutil

    import torch

    src = repo_root() / "data" / "models"
    job = next(j for j in shipped_jobs() if j.name == "control_node_lab_3seg")
    for name in (job.name, *job.needs):
        shutil.copy(src / f"{name}.pt", tmp_path / f"{name}.pt")
    record = torch.load(src / f"{job.name}.pt", weights_only=True)
    tc = record["train_config"]
    assert (tc["start_weight"], tc["settle_steps"]) == (1.0, 0) and "ema_decay" not in tc  # trained before it existed
    assert job_is_done(job, tmp_path) == (True, "done")
    for key, value in (("start_weight", 3.0), ("ema_decay", 0.998), ("settle_steps", 20)):
        torch.save({**record, "train_config": {**record["train_config"], key: value}}, tmp_path / f"{job.name}.pt")
        assert job_is_done(job, tmp_path) == (False, f"trained with the removed option {key}={value!r}")
    torch.save({**record, "train_config": {**record["train_config"], "start_steps": 3}}, tmp_path / f"{job.name}.pt")
    assert job_is_done(job, tmp_path) == (True, "done")  # a no-op at start_weight 1


def test_a_hinge_field_does_not_make_the_paper_term_policy_stale(tmp_path):
    """``clear_weight`` and the hinge's other fields change the clearance policy's training, not
    the paper-term policy's (it never reads them): a different value there is stale for the
    first and done for the second; a field both read (``lr``) is stale for both."""
    import shutil

    import torch

    src = repo_root() / "data" / "models"
    jobs = {j.params.get("term", "hinge"): j for j in shipped_jobs() if j.kind == "control_obstacle"}
    assert set(jobs) == {"hinge", "paper"}
    for term, job in jobs.items():
        for name in (job.name, *job.needs):
            shutil.copy(src / f"{name}.pt", tmp_path / f"{name}.pt")
        record = torch.load(src / f"{job.name}.pt", weights_only=True)
        assert job_is_done(job, tmp_path) == (True, "done")
        for change, stale in (({"clear_weight": 31.0, "margin": 0.02}, term == "hinge"), ({"lr": 1e-5}, True)):
            torch.save({**record, "train_config": {**record["train_config"], **change}}, tmp_path / f"{job.name}.pt")
            assert job_is_done(job, tmp_path) == ((False, "trained with another config") if stale else (True, "done"))
