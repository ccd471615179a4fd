"""The README's generated blocks match the figures they are copied from."""

import pytest

from tdcr_lib.experiments.readme import sync_readme
from tdcr_lib.report import repo_root


def test_readme_blocks_match_figures():
    readme = repo_root() / "README.md"
    assert "<!-- figures/" in readme.read_text()
    stale = sync_readme(readme, figures=repo_root() / "figures", check=True)
    assert not stale, f"README blocks out of date (python -m tdcr_lib readme): {stale}"


def test_sync_rewrites_and_names_blocks(tmp_path):
    (tmp_path / "figures").mkdir()
    (tmp_path / "figures" / "t.md").write_text("# Title\n\n| a |\n|---|\n| 1 |\n")
    readme = tmp_path / "README.md"
    readme.write_text("intro\n<!-- figures/t.md -->\nold\n<!-- end -->\nafter\n")
    assert sync_readme(readme, figures=tmp_path / "figures", check=True) == ["figures/t.md"]
    assert "old" in readme.read_text()  # check only compares
    assert sync_readme(readme, figures=tmp_path / "figures") == ["figures/t.md"]
    assert readme.read_text() == "intro\n<!-- figures/t.md -->\n\n| a |\n|---|\n| 1 |\n\n<!-- end -->\nafter\n"
    assert sync_readme(readme, figures=tmp_path / "figures", check=True) == []
    readme.write_text("<!-- figures/missing.md -->\n<!-- end -->\n")
    with pytest.raises(FileNotFoundError, match="missing.md"):
        sync_readme(readme, figures=tmp_path / "figures")
