"""The main job: execute the study's notebooks in order and collect the results.

Notebooks register themselves by file name: every ``notebooks/NN_*.ipynb`` runs, in the
order of ``NN``. Each is executed headless with nbclient; a failing cell stops the run
with a message naming the notebook, the cell and the error. Executed copies (with their
outputs) are written to ``build/executed/``; a full run (not ``--fast``) also writes them back
over ``notebooks/NN_*.ipynb`` (:func:`publish_outputs`), so that the committed notebooks show
the last full run's figures and tables on the web, without the cells' timing metadata or the
machine's absolute paths.
"""

from __future__ import annotations

import os
import re
import sys
import time
from pathlib import Path

import nbformat
from nbclient import NotebookClient
from nbclient.exceptions import CellExecutionError, CellTimeoutError, DeadKernelError

from ..report import assemble_results, figures_dir, git_commit, repo_root

__all__ = ["ReproduceError", "study_notebooks", "run_notebook", "reproduce", "publish_outputs"]

_PATTERN = re.compile(r"^(\d\d)_.+\.ipynb$")


class ReproduceError(RuntimeError):
    """A notebook of the study failed."""


def study_notebooks(folder: Path | None = None) -> list[Path]:
    """The study's notebooks in run order (``NN_name.ipynb``)."""
    folder = Path(folder) if folder else repo_root() / "notebooks"
    found = sorted(p for p in folder.glob("*.ipynb") if _PATTERN.match(p.name))
    numbers = [p.name[:2] for p in found]
    dupes = sorted({n for n in numbers if numbers.count(n) > 1})
    if dupes:
        raise ReproduceError(f"two notebooks share the number(s) {dupes} in {folder}")
    return found


def run_notebook(path: Path, *, timeout: int = 7200, out_dir: Path | None = None, log=print) -> Path:
    """Execute one notebook top to bottom in its own folder; returns the executed copy."""
    nb = nbformat.read(path, as_version=4)
    client = NotebookClient(
        nb, timeout=timeout, kernel_name="python3", resources={"metadata": {"path": str(path.parent)}}
    )
    code_cells = [i for i, c in enumerate(nb.cells) if c.cell_type == "code"]
    with client.setup_kernel():
        for n, index in enumerate(code_cells, start=1):
            cell = nb.cells[index]
            t0 = time.perf_counter()
            try:
                client.execute_cell(cell, index)
            except (CellExecutionError, CellTimeoutError, DeadKernelError) as exc:
                first_line = cell.source.strip().splitlines()[0][:80] if cell.source.strip() else ""
                detail = getattr(exc, "ename", type(exc).__name__)
                value = getattr(exc, "evalue", str(exc).strip().splitlines()[-1] if str(exc).strip() else "")
                raise ReproduceError(
                    f"{path.name}: cell {index} (code cell {n} of {len(code_cells)}, "
                    f"'{first_line}') failed: {detail}: {value}"
                ) from None
            dt = time.perf_counter() - t0
            if dt > 5:
                log(f"    cell {index} ({n}/{len(code_cells)}) {dt:.1f} s")
    out_dir = out_dir or repo_root() / "build" / "executed"
    out_dir.mkdir(parents=True, exist_ok=True)
    out = out_dir / path.name
    nbformat.write(nb, out)
    return out


def publish_outputs(executed: Path, target: Path) -> Path:
    """Write the executed notebook ``executed`` over ``target`` (its source), keeping
    ``target``'s metadata (the jupytext pairing) and dropping what churns between runs:
    each cell's execution timestamps, and the repository's absolute path in text outputs
    (written relative). Returns ``target``."""
    nb = nbformat.read(executed, as_version=4)
    src = nbformat.read(target, as_version=4)
    if [c.source for c in nb.cells] != [c.source for c in src.cells]:
        raise ReproduceError(f"{target.name} changed while it ran; not overwriting it with the executed copy")
    root = str(repo_root())
    for cell in nb.cells:
        cell.metadata.pop("execution", None)
        for out in cell.get("outputs", []):
            if "text" in out:
                out["text"] = out["text"].replace(root + os.sep, "").replace(root, ".")
            for key in ("text/plain", "text/markdown", "text/html"):
                if key in out.get("data", {}):
                    out["data"][key] = out["data"][key].replace(root + os.sep, "").replace(root, ".")
    nb.metadata = src.metadata
    nbformat.write(nb, target)
    return target


def reproduce(fast: bool = False, only: list[str] | None = None, log=print) -> Path:
    """Run every study notebook (or those whose number is in ``only``), then write
    ``results.md``. ``fast`` sets ``TDCR_FAST=1`` for the notebooks' kernels."""
    os.environ["TDCR_FAST"] = "1" if fast else "0"
    notebooks = study_notebooks()
    if only:
        notebooks = [p for p in notebooks if p.name[:2] in {o.zfill(2) for o in only}]
        if not notebooks:
            raise ReproduceError(f"no notebook numbered {only}")
    mode = "fast (TDCR_FAST=1)" if fast else "full"
    log(f"tdcr_lib reproduce: {len(notebooks)} notebook(s), {mode} mode, figures -> {figures_dir()}")
    start = time.perf_counter()
    commit = git_commit()  # the code that runs (publishing the notebooks' outputs changes the tree)
    told = os.environ.get("TDCR_GIT_COMMIT")
    os.environ["TDCR_GIT_COMMIT"] = commit  # the kernels record it in their sections and checkpoints
    try:
        for i, path in enumerate(notebooks, start=1):
            t0 = time.perf_counter()
            log(f"[{i}/{len(notebooks)}] {path.name} ...")
            sys.stdout.flush()
            executed = run_notebook(path, log=log)
            if not fast:  # the committed notebook shows the last full run
                publish_outputs(executed, path)
            log(f"[{i}/{len(notebooks)}] {path.name} done in {time.perf_counter() - t0:.1f} s")
    finally:
        if told is None:
            os.environ.pop("TDCR_GIT_COMMIT", None)
        else:
            os.environ["TDCR_GIT_COMMIT"] = told
    results = assemble_results(mode, commit)
    if not fast:  # the README's tables that are copies of figures/
        from .readme import sync_readme

        log(f"README blocks rewritten: {', '.join(sync_readme()) or 'none (up to date)'}")
    if not only:  # the README's animation, from a twin run (about 20 s)
        from .animation import demo_animation

        log(f"demo animation -> {demo_animation(figures_dir() / 'demo.gif')}")
    log(f"all notebooks ran in {time.perf_counter() - start:.1f} s; results: {results}")
    return results
