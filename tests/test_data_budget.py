"""``data/`` stays small: what the repository ships there (models, small evaluation sets) is
under 30 MB in all; datasets made on demand go to ``data/generated/``, which git ignores."""

from tdcr_lib.report import repo_root

LIMIT_BYTES = 30_000_000


def test_shipped_data_is_under_30_mb():
    data = repo_root() / "data"
    shipped = [p for p in data.rglob("*") if p.is_file() and "generated" not in p.relative_to(data).parts]
    total = sum(p.stat().st_size for p in shipped)
    assert total < LIMIT_BYTES, f"data/ ships {total / 1e6:.2f} MB (limit {LIMIT_BYTES / 1e6:.0f} MB)"
