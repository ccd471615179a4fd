"""The README's generated blocks: tables copied from ``figures/`` so that they cannot drift.

A block in ``README.md`` is::

    <!-- figures/table_comparison_shapes.md -->
    ...the file's content, without its first heading...
    <!-- end -->

:func:`sync_readme` rewrites every block from its file (``python -m tdcr_lib readme``; a full
``reproduce`` does it last); ``check=True`` only reports the blocks that differ from their
files (the tests fail on any), naming them.
"""

from __future__ import annotations

import re
from pathlib import Path

from ..report import figures_dir, repo_root

__all__ = ["sync_readme", "block_text"]

_BLOCK = re.compile(r"(<!-- (figures/[\w./-]+\.md) -->\n)(.*?)(<!-- end -->)", re.S)


def block_text(path: Path) -> str:
    """What a block holds: the file's text without its first ``#`` heading line."""
    lines = path.read_text().strip().splitlines()
    if lines and lines[0].startswith("# "):
        lines = lines[1:]
    return "\n".join(lines).strip() + "\n"


def sync_readme(
    readme: str | Path | None = None, *, figures: str | Path | None = None, check: bool = False
) -> list[str]:
    """Rewrite (or with ``check`` only compare) the README's generated blocks; returns the
    names of the blocks that were (or would be) changed. A block naming a missing file is a
    ``FileNotFoundError``."""
    readme = Path(readme) if readme is not None else repo_root() / "README.md"
    figures = Path(figures) if figures is not None else figures_dir()
    text = readme.read_text()
    stale: list[str] = []

    def fill(m: re.Match) -> str:
        src = figures / Path(m.group(2)).relative_to("figures")
        if not src.is_file():
            raise FileNotFoundError(f"{readme.name}: block {m.group(2)} names a missing file ({src})")
        body = "\n" + block_text(src) + "\n"
        if m.group(3) != body:
            stale.append(m.group(2))
        return m.group(1) + body + m.group(4)

    new = _BLOCK.sub(fill, text)
    if stale and not check:
        readme.write_text(new)
    return stale
