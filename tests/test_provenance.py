"""Everything shipped says which code made it: a clean commit, never ``-dirty`` or unknown.

Checkpoints (``data/models``, the study's included), the result sections of ``figures/results.md``
and the benchmark sections of ``figures/benchmarks.md``. A file made from a tree with
uncommitted changes cannot be traced back to code, so it is refused here, by name."""

import re

import pytest
import torch

from tdcr_lib.report import repo_root

ROOT = repo_root()
HEX = re.compile(r"^[0-9a-f]{40}$")
CHECKPOINTS = sorted((ROOT / "data" / "models").rglob("*.pt"))


def test_the_shipped_checkpoints_are_found():
    assert len(CHECKPOINTS) >= 60  # 18 shipped + 48 of the comparison study


@pytest.mark.parametrize("path", CHECKPOINTS, ids=lambda p: str(p.relative_to(ROOT / "data" / "models")))
def test_every_shipped_checkpoint_was_made_at_a_clean_commit(path):
    record = torch.load(path, map_location="cpu", weights_only=True)
    commit = record.get("git_commit", "")
    assert HEX.match(commit), f"{path.name}: made at {commit!r}, not a clean commit"


def _recorded_commits(text: str) -> list[str]:
    return re.findall(r"commit `?([0-9a-f]{7,40}(?:-dirty)?|unknown)", text)


def test_no_result_section_was_made_at_a_dirty_commit():
    text = (ROOT / "figures" / "results.md").read_text()
    commits = _recorded_commits(text)
    assert commits, "results.md records no commit"
    bad = [c for c in commits if not HEX.match(c)]
    assert not bad, f"figures/results.md names commits that are not clean: {bad}"


SECTIONS = sorted((ROOT / "figures" / "sections").glob("*.md"))


@pytest.mark.parametrize("path", SECTIONS, ids=lambda p: p.stem)
def test_every_result_section_names_the_clean_commit_of_a_full_run(path):
    """Each notebook's part of ``results.md`` ends with the commit and mode that made it."""
    last = path.read_text().strip().splitlines()[-1]
    m = re.fullmatch(r"_Made at commit `([^`]+)`, (.+) mode\._", last)
    assert m, f"{path.name} does not say which commit made it (last line {last!r})"
    assert HEX.match(m.group(1)), f"{path.name}: made at {m.group(1)!r}, not a clean commit"
    assert m.group(2) == "full", f"{path.name}: made in {m.group(2)} mode"


def test_the_reproduce_wall_time_names_a_clean_commit():
    text = (ROOT / "figures" / "reproduce.md").read_text()
    commits = _recorded_commits(text)
    assert commits and all(HEX.match(c) for c in commits), f"figures/reproduce.md: {commits}"
    assert "Mode full" in text


def test_no_benchmark_section_was_made_at_a_dirty_commit():
    text = (ROOT / "figures" / "benchmarks.md").read_text()
    sections = re.split(r"^## ", text, flags=re.M)[1:]
    assert sections
    bad = []
    for sec in sections:
        name = sec.splitlines()[0]
        commits = _recorded_commits(sec)
        if not commits or not all(HEX.match(c) for c in commits):
            bad.append((name, commits))
    assert not bad, f"figures/benchmarks.md sections without a clean commit: {bad}"


def test_the_check_catches_a_dirty_commit():
    assert not HEX.match("80d8cd9f4073da8130115c7ce468b09b4032efb6-dirty")
    assert _recorded_commits("_Made at commit `abc1234-dirty`, full mode._") == ["abc1234-dirty"]
    assert _recorded_commits("Machine: commit unknown; cores 2") == ["unknown"]
