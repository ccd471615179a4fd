"""The main job: execute the study's notebooks in order and collect the results.

Notebooks register themselves by file name: every ``notebooks/NN_*.ipynb`` runs, in the
order of ``NN``. Each is executed headless with nbclient; a failing cell stops the run
with a message naming the notebook, the cell and the error. Executed copies (with their
outputs) are written to ``build/executed/``; a full run (not ``--fast``) also writes them back
over ``notebooks/NN_*.ipynb`` (:func:`publish_outputs`), so that the committed notebooks show
the last full run's figures and tables on the web, without the cells' timing metadata or the
machine's absolute paths.

The notebooks do not read each other's outputs (each trains into ``build/`` and evaluates the
shipped models), so :func:`reproduce` runs them in parallel *lanes*: ``jobs`` notebooks at a
time, each in its own process with ``cores // jobs`` threads (never more threads than cores:
oversubscribed OpenMP loops slow the closed-loop notebooks down many times over), longest
first by the last run's wall times. The wall times go to ``reproduce.md`` / ``reproduce.json``
beside the figures.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import time
from contextlib import ExitStack
from pathlib import Path

import nbformat
from nbclient import NotebookClient
from nbclient.exceptions import CellExecutionError, CellTimeoutError, DeadKernelError

from ..report import assemble_results, figures_dir, git_commit, machine_info, markdown_table, repo_root

__all__ = [
    "ReproduceError",
    "study_notebooks",
    "run_notebook",
    "reproduce",
    "publish_outputs",
    "lane_order",
    "default_jobs",
]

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


def _last_line(exc: BaseException) -> str:
    """The last non-blank line of ``exc``'s message ("" if it has none)."""
    text = str(exc).strip()
    return text.splitlines()[-1] if text else ""


KERNEL_START_TRIES = 3
"""Kernel starts :func:`run_notebook` tries before it gives up. A kernel can die before it
answers its first request when several start at once on a loaded machine (CI's test
workers and the lanes' notebooks: "Kernel died before replying to kernel_info"); no cell has
run then, so a fresh kernel loses nothing."""


def _start_kernel(nb, path: Path, timeout: int, stack: ExitStack, log) -> NotebookClient:
    """A client of ``nb`` with a started kernel, its shutdown pushed onto ``stack``; up to
    :data:`KERNEL_START_TRIES` fresh kernels (new ports) when one dies or stays silent at
    start, each retry logged; then a :class:`ReproduceError` naming the notebook."""
    for attempt in range(1, KERNEL_START_TRIES + 1):
        client = NotebookClient(
            nb, timeout=timeout, kernel_name="python3", resources={"metadata": {"path": str(path.parent)}}
        )
        try:
            stack.enter_context(client.setup_kernel())
            return client
        except RuntimeError as exc:  # DeadKernelError and the start timeout are RuntimeErrors
            why = _last_line(exc) or type(exc).__name__
            if attempt == KERNEL_START_TRIES:
                raise ReproduceError(
                    f"{path.name}: the notebook's kernel did not start ({KERNEL_START_TRIES} tries; last: {why})"
                ) from None
            log(
                f"    {path.name}: the kernel did not start ({why}); "
                f"starting a fresh one ({attempt + 1}/{KERNEL_START_TRIES})"
            )
    raise AssertionError("unreachable")


def run_notebook(path: Path, *, timeout: int = 7200, out_dir: Path | None = None, log=print) -> Path:
    """Execute one notebook top to bottom in its own folder; returns the executed copy."""
    nb = nbformat.read(path, as_version=4)
    code_cells = [i for i, c in enumerate(nb.cells) if c.cell_type == "code"]
    with ExitStack() as stack:
        client = _start_kernel(nb, path, timeout, stack, log)
        for n, index in enumerate(code_cells, start=1):
            cell = nb.cells[index]
            t0 = time.perf_counter()
            try:
                client.execute_cell(cell, index)
            except (CellExecutionError, CellTimeoutError, DeadKernelError) as exc:
                first_line = cell.source.strip().splitlines()[0][:80] if cell.source.strip() else ""
                detail = getattr(exc, "ename", type(exc).__name__)
                value = getattr(exc, "evalue", _last_line(exc))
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


def default_jobs(n_notebooks: int = 6) -> int:
    """Lanes for a machine: one per core, at most one per notebook."""
    return max(1, min(n_notebooks, os.cpu_count() or 1))


def lane_order(notebooks: list[Path], last: dict[str, float] | None = None) -> list[Path]:
    """Longest first by the last run's wall times (seconds by notebook file name); notebooks
    without a time keep their numeric order, after the timed ones. Longest-first keeps the
    lanes even: the longest notebook does not start last, beside an idle lane."""
    last = last or {}
    timed = sorted((p for p in notebooks if p.name in last), key=lambda p: -last[p.name])
    return timed + [p for p in notebooks if p.name not in last]


def _thread_env(threads: int) -> dict[str, str]:
    n = str(threads)
    return {"OMP_NUM_THREADS": n, "MKL_NUM_THREADS": n, "OPENBLAS_NUM_THREADS": n, "NUMBA_NUM_THREADS": n}


def _kernel_threads() -> int:
    """The torch threads a notebook kernel started from this process uses: ``OMP_NUM_THREADS``
    when it is set to a positive integer (the kernel inherits it), else one per core."""
    try:
        n = int(os.environ.get("OMP_NUM_THREADS", ""))
    except ValueError:
        n = 0
    return n if n > 0 else (os.cpu_count() or 1)


def _last_times(mode: str) -> dict[str, float]:
    path = figures_dir() / "reproduce.json"
    try:
        record = json.loads(path.read_text())
    except (OSError, ValueError):
        return {}
    if record.get("mode") != mode:
        return {}
    return {k: float(v["seconds"]) for k, v in record.get("notebooks", {}).items()}


def _run_lanes(notebooks: list[Path], jobs: int, fast: bool, log, logs: Path | None = None) -> dict[str, dict]:
    """Run the notebooks ``jobs`` at a time, each in a child process (``python -m
    tdcr_lib.experiments.runner``) with its share of the cores, its output in ``logs``
    (default ``build/reproduce/``). A failure stops new starts; the running notebooks finish
    (their work is kept) before the error is raised."""
    threads = max(1, (os.cpu_count() or 1) // jobs)
    logs = repo_root() / "build" / "reproduce" if logs is None else Path(logs)
    logs.mkdir(parents=True, exist_ok=True)
    env = dict(os.environ, **_thread_env(threads))
    queue = lane_order(notebooks, _last_times("fast" if fast else "full"))
    free = list(range(1, jobs + 1))
    running: dict[subprocess.Popen, tuple[Path, int, float, Path]] = {}
    times: dict[str, dict] = {}
    failures: list[str] = []
    log(f"  {jobs} lane(s), {threads} thread(s) each; logs in {logs}/")
    while queue or running:
        while queue and free and not failures:
            path = queue.pop(0)
            lane = free.pop(0)
            out = logs / f"{path.stem}.log"
            cmd = [sys.executable, "-m", "tdcr_lib.experiments.runner", str(path)]
            if not fast:
                cmd.append("--publish")
            handle = out.open("w")
            child = subprocess.Popen(cmd, env=env, stdout=handle, stderr=subprocess.STDOUT, cwd=repo_root())
            handle.close()
            running[child] = (path, lane, time.perf_counter(), out)
            log(f"  lane {lane}: {path.name} started")
            sys.stdout.flush()
        if not running:
            break
        time.sleep(1.0)
        for child in [c for c in running if c.poll() is not None]:
            path, lane, t0, out = running.pop(child)
            free.append(lane)
            free.sort()
            dt = time.perf_counter() - t0
            if child.returncode == 0:
                times[path.name] = {"seconds": round(dt, 1), "lane": lane, "threads": threads}
                log(f"  lane {lane}: {path.name} done in {dt:.1f} s")
            else:
                lines = [ln for ln in out.read_text(errors="replace").splitlines() if ln.strip()]
                failures.append(f"{lines[-1] if lines else f'exit code {child.returncode}'} (log: {out})")
                log(f"  lane {lane}: {path.name} FAILED after {dt:.1f} s")
            sys.stdout.flush()
        queue = [] if failures else queue
    if failures:
        raise ReproduceError("; ".join(failures))
    return times


def _write_times(mode: str, commit: str, jobs: int, times: dict[str, dict], wall: float) -> Path:
    """``reproduce.json`` (read back by the next run's lane order) and ``reproduce.md``."""
    out = figures_dir()
    info = machine_info()
    info.pop("torch threads", None)
    info.pop("numba threads", None)
    info.pop("commit", None)
    record = {"mode": mode, "commit": commit, "jobs": jobs, "wall_seconds": round(wall, 1), "machine": info}
    record["notebooks"] = dict(sorted(times.items()))
    (out / "reproduce.json").write_text(json.dumps(record, indent=1) + "\n")
    rows = [[name, v["lane"], v["threads"], f"{v['seconds'] / 60:.1f}"] for name, v in sorted(times.items())]
    serial = sum(v["seconds"] for v in times.values())
    text = (
        "# Wall time of `python -m tdcr_lib reproduce`\n\n"
        f"Mode {mode}, {jobs} lane(s), commit `{commit}`; machine: {info['cpu']}, {info['cores']} cores, "
        f"torch {info['torch']}, python {info['python']}. Written by `reproduce` (all notebooks).\n\n"
        + markdown_table(["notebook", "lane", "threads", "wall (min)"], rows)
        + f"\nTotal wall time {wall / 60:.1f} min; the notebooks' times add up to {serial / 60:.1f} min.\n"
    )
    path = out / "reproduce.md"
    path.write_text(text)
    return path


def reproduce(fast: bool = False, only: list[str] | None = None, jobs: int | None = None, log=print) -> Path:
    """Run every study notebook (or those whose number is in ``only``), then write
    ``results.md``. ``fast`` sets ``TDCR_FAST=1`` for the notebooks' kernels. ``jobs``
    notebooks run at a time (default: one lane per core, see :func:`default_jobs`); with
    ``jobs=1`` they run one after another in this process."""
    os.environ["TDCR_FAST"] = "1" if fast else "0"
    notebooks = study_notebooks()
    if only:
        notebooks = [p for p in notebooks if p.name[:2] in {o.zfill(2) for o in only}]
        if not notebooks:
            raise ReproduceError(f"no notebook numbered {only}")
    jobs = default_jobs(len(notebooks)) if jobs is None else int(jobs)
    if jobs < 1:
        raise ReproduceError(f"jobs must be at least 1, got {jobs}")
    jobs = min(jobs, len(notebooks))
    mode = "fast (TDCR_FAST=1)" if fast else "full"
    log(f"tdcr_lib reproduce: {len(notebooks)} notebook(s), {mode} mode, figures -> {figures_dir()}")
    start = time.perf_counter()
    commit = git_commit()  # the code that runs (publishing the notebooks' outputs changes the tree)
    told = os.environ.get("TDCR_GIT_COMMIT")
    os.environ["TDCR_GIT_COMMIT"] = commit  # the kernels record it in their sections and checkpoints
    times: dict[str, dict] = {}
    try:
        if jobs > 1:
            times = _run_lanes(notebooks, jobs, fast, log)
        else:
            for i, path in enumerate(notebooks, start=1):
                t0 = time.perf_counter()
                log(f"[{i}/{len(notebooks)}] {path.name} ...")
                sys.stdout.flush()
                executed = run_notebook(path, log=log)
                if not fast:  # the committed notebook shows the last full run
                    publish_outputs(executed, path)
                dt = time.perf_counter() - t0
                times[path.name] = {"seconds": round(dt, 1), "lane": 1, "threads": _kernel_threads()}
                log(f"[{i}/{len(notebooks)}] {path.name} done in {dt:.1f} s")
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
    wall = time.perf_counter() - start
    if not only:
        log(f"wall times -> {_write_times('fast' if fast else 'full', commit, jobs, times, wall)}")
    log(f"all notebooks ran in {wall:.1f} s; results: {results}")
    return results


def _main(argv: list[str] | None = None) -> int:
    """One lane's notebook: ``python -m tdcr_lib.experiments.runner NOTEBOOK [--publish]``."""
    import argparse

    parser = argparse.ArgumentParser(prog="python -m tdcr_lib.experiments.runner", description=_main.__doc__)
    parser.add_argument("notebook", type=Path)
    parser.add_argument("--publish", action="store_true", help="write the outputs over the notebook")
    args = parser.parse_args(argv)
    try:
        executed = run_notebook(args.notebook, log=lambda m: print(m, flush=True))
        if args.publish:
            publish_outputs(executed, args.notebook)
    except ReproduceError as exc:
        print(f"reproduce failed: {exc}", flush=True)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(_main())
