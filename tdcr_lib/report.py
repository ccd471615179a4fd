"""Where results go, and the study's results file.

Figures and tables land in ``figures/`` at the repository root (``TDCR_FIGURES``
overrides it). Under ``TDCR_FAST=1`` they go to ``build/fast/figures/`` instead, so a
test run never overwrites the committed full-run results with reduced-size numbers.

Each notebook writes its tables as one Markdown *section*
(``figures/sections/NN_name.md``, :func:`write_section`); :func:`assemble_results`
concatenates the sections in notebook order into ``figures/results.md``.
"""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

__all__ = [
    "fast_mode",
    "repo_root",
    "figures_dir",
    "write_section",
    "assemble_results",
    "markdown_table",
    "value_range",
    "write_csv",
    "git_commit",
    "machine_info",
    "checkpoint_machine",
]


def fast_mode() -> bool:
    """True when ``TDCR_FAST=1`` (CI and tests): sizes and iteration counts shrink."""
    value = os.environ.get("TDCR_FAST", "0").strip().lower()
    if value in ("1", "true", "yes", "on"):
        return True
    if value in ("", "0", "false", "no", "off"):
        return False
    raise ValueError(f"TDCR_FAST must be 0 or 1, got {value!r}")


def repo_root() -> Path:
    """The repository root (the folder holding ``pyproject.toml`` above the package)."""
    here = Path(__file__).resolve().parent.parent
    if (here / "pyproject.toml").is_file():
        return here
    return Path.cwd()


def figures_dir() -> Path:
    """Output folder for figures and tables (created)."""
    if os.environ.get("TDCR_FIGURES"):
        out = Path(os.environ["TDCR_FIGURES"])
    elif fast_mode():
        out = repo_root() / "build" / "fast" / "figures"
    else:
        out = repo_root() / "figures"
    out.mkdir(parents=True, exist_ok=True)
    return out


def git_commit() -> str:
    """Current commit hash (``-dirty`` if tracked files outside ``figures/`` changed), or ``unknown``.
    ``TDCR_GIT_COMMIT`` overrides it: a sweep sets it on its workers (which may run on a machine
    without the repository) to the commit the sweep's driver ran from."""
    told = os.environ.get("TDCR_GIT_COMMIT", "").strip()
    if told:
        return told
    try:
        root = repo_root()
        rev = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True, timeout=10
        ).stdout.strip()
        # outputs under figures/ do not make the code dirty (results.md always differs mid-run)
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no", "--", ".", ":(exclude)figures"],
            cwd=root,
            capture_output=True,
            text=True,
            timeout=10,
        ).stdout.strip()
        return (rev or "unknown") + ("-dirty" if rev and dirty else "")
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def machine_info() -> dict[str, str]:
    """The machine a number was measured on: CPU, cores, threads, versions, OS and commit."""
    import platform

    import numpy as np
    import torch

    cpu = platform.processor() or "unknown"
    try:
        fields: dict[str, str] = {}
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            key, _, value = line.partition(":")
            fields.setdefault(key.strip(), value.strip())
            if not line.strip():  # the first processor's block is enough
                break
        if "model name" in fields:
            # a virtual machine may name only the line ("AMD EPYC"): the family and model tell the
            # generation, and the vector width picks the BLAS and OpenCV kernels, so the last bits
            flags = set(fields.get("flags", "").split())
            simd = "AVX-512" if "avx512f" in flags else "AVX2" if "avx2" in flags else "no AVX2"
            cpu = (
                f"{fields['model name']} (family {fields.get('cpu family', '?')}, "
                f"model {fields.get('model', '?')}, {simd})"
            )
    except OSError:
        pass
    import numba

    return {
        "cpu": cpu,
        "cores": str(os.cpu_count()),
        "torch threads": str(torch.get_num_threads()),
        "numba threads": str(numba.config.NUMBA_NUM_THREADS),
        "python": platform.python_version(),
        "torch": torch.__version__,
        "numpy": np.__version__,
        "numba": numba.__version__,
        "os": platform.platform(),
        "commit": git_commit(),
    }


def checkpoint_machine() -> dict[str, str]:
    """:func:`machine_info` as a checkpoint records it: plain strings (torch's version is a
    str subclass that ``weights_only`` loading refuses), without the commit (recorded apart)."""
    info = {k: str(v) for k, v in machine_info().items()}
    info.pop("commit", None)
    return info


def value_range(values, digits: int = 2) -> str:
    """``"lo-hi"`` of ``values`` at ``digits`` decimals, one number where both print alike
    (a single trajectory under ``TDCR_FAST=1``)."""
    vals = [float(v) for v in values]
    if not vals:
        raise ValueError("value_range needs at least one value")
    lo, hi = f"{min(vals):.{digits}f}", f"{max(vals):.{digits}f}"
    return lo if lo == hi else f"{lo}-{hi}"


def markdown_table(header: list[str], rows: list[list], digits: int = 3) -> str:
    """A GitHub Markdown table; floats are written with ``digits`` decimals."""
    fmt = lambda v: f"{v:.{digits}f}" if isinstance(v, float) else str(v)  # noqa: E731
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(fmt(v) for v in row) + " |" for row in rows]
    return "\n".join(lines) + "\n"


def write_csv(path: str | Path, header: list[str], rows: list[list]) -> Path:
    """The one CSV writer of the study's tables: a header line, then a line per row; floats
    with 6 decimals, anything else as ``str`` (a comma inside a value becomes ``;``, so every
    line splits into as many fields as the header). A row of the wrong length is refused."""
    bad = [i for i, r in enumerate(rows) if len(r) != len(header)]
    if bad:
        raise ValueError(f"{Path(path).name}: row {bad[0]} has {len(rows[bad[0]])} values, the header {len(header)}")
    cell = lambda v: f"{v:.6f}" if isinstance(v, float) else str(v).replace(",", ";")  # noqa: E731
    lines = [",".join(header)] + [",".join(cell(v) for v in r) for r in rows]
    path = Path(path)
    path.write_text("\n".join(lines) + "\n")
    return path


def write_section(name: str, markdown: str) -> Path:
    """Store one notebook's part of ``results.md`` as ``sections/<name>.md``, ending with
    the commit and mode that made it (a section is rewritten only when its notebook runs)."""
    folder = figures_dir() / "sections"
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{name}.md"
    mode = "fast (TDCR_FAST=1)" if fast_mode() else "full"
    path.write_text(markdown.rstrip() + f"\n\n_Made at commit `{git_commit()}`, {mode} mode._\n")
    return path


def assemble_results(mode: str | None = None, commit: str | None = None) -> Path:
    """Concatenate every section, in notebook order, into ``results.md``; ``commit`` is the
    commit it is assembled at (default: read now); each section names the commit that made it."""
    out = figures_dir()
    mode = mode or ("fast (TDCR_FAST=1)" if fast_mode() else "full")
    parts = [
        "# tdcr_lib results\n",
        "Every number below is produced by the notebooks in `notebooks/`; regenerate all of "
        "them with `python -m tdcr_lib reproduce` (this file is rewritten at the end).\n",
        f"Mode: {mode}. Assembled at commit `{commit or git_commit()}`; each section names the commit that "
        "made it (sections made before sections recorded it name none).\n",
    ]
    for section in sorted((out / "sections").glob("*.md")):
        parts.append(section.read_text())
    path = out / "results.md"
    path.write_text("\n".join(parts))
    return path
