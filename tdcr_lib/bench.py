"""Benchmarks: ``python -m tdcr_lib bench`` writes ``figures/benchmarks.md``.

Each benchmark returns rows ``(name, measured, unit, target, met)``; the file records
the machine it ran on. Timings are the median of repeated runs after a warm-up (numba
compilation and first-call costs are reported separately, not hidden in the median).
"""

from __future__ import annotations

import os
import platform
import statistics
import time
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from .prior import prior_closed_form
from .report import figures_dir, git_commit, markdown_table
from .spec import RobotSpec
from .truth import truth_shape

__all__ = ["machine_info", "run_benchmarks", "BENCHMARKS"]


def machine_info() -> dict[str, str]:
    cpu = platform.processor() or "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    import numba

    return {"cpu": cpu, "cores": str(os.cpu_count()), "torch threads": str(torch.get_num_threads()),
            "numba threads": str(numba.config.NUMBA_NUM_THREADS), "python": platform.python_version(),
            "torch": torch.__version__, "numpy": np.__version__, "numba": numba.__version__,
            "os": platform.platform(), "commit": git_commit()}


def _median_time(fn: Callable[[], object], repeats: int, inner: int = 1) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(inner):
            fn()
        times.append((time.perf_counter() - t0) / inner)
    return statistics.median(times)


def bench_truth(fast: bool) -> list[tuple]:
    spec = RobotSpec.paper(3)
    rng = np.random.default_rng(0)
    t0 = time.perf_counter()
    truth_shape(torch.from_numpy(spec.sample_actions(2, rng)), spec)  # compile / load cache
    first = time.perf_counter() - t0
    batch = 1000
    actions = torch.from_numpy(spec.sample_actions(batch, rng))
    rows = [("truth: first call (numba compile or cache load)", first * 1e3, "ms", "-", "-")]
    for payload in (0.0, 0.02):
        dt = _median_time(lambda: truth_shape(actions, spec, payload=payload), 2 if fast else 5)
        rate = batch / dt
        rows.append((f"truth: 3-segment solves/s, batch {batch}, payload {payload * 1e3:g} g",
                     rate, "1/s", ">= 1000", "yes" if rate >= 1000 else "NO"))
    return rows


def bench_prior(fast: bool) -> list[tuple]:
    spec = RobotSpec.paper(3)
    rng = np.random.default_rng(0)
    rows = []
    for dtype in (torch.float64, torch.float32):
        for batch, target in ((1, 0.2), (256, 1.0)):
            actions = torch.from_numpy(spec.sample_actions(batch, rng)).to(dtype)
            with torch.no_grad():
                prior_closed_form(actions, spec)
                dt = _median_time(lambda: prior_closed_form(actions, spec), 5 if fast else 21,
                                  inner=20 if fast else 100)
            name = f"prior closed form: 3 segments, batch {batch}, {str(dtype).replace('torch.', '')}"
            rows.append((name, dt * 1e3, "ms", f"< {target}", "yes" if dt * 1e3 < target else "NO"))
    return rows


BENCHMARKS: dict[str, Callable[[bool], list[tuple]]] = {"truth": bench_truth, "prior": bench_prior}


def run_benchmarks(fast: bool = False, only: list[str] | None = None, out: Path | None = None,
                   log=print) -> Path:
    """Run the benchmarks (all, or those named in ``only``) and write the Markdown file."""
    names = only or list(BENCHMARKS)
    unknown = [n for n in names if n not in BENCHMARKS]
    if unknown:
        raise ValueError(f"unknown benchmark(s) {unknown}; known: {list(BENCHMARKS)}")
    rows = []
    for name in names:
        log(f"bench {name} ...")
        for row in BENCHMARKS[name](fast):
            log(f"  {row[0]}: {row[1]:.4g} {row[2]} (target {row[3]}, met: {row[4]})")
            rows.append(row)
    info = machine_info()
    text = ["# Benchmarks\n",
            "Written by `python -m tdcr_lib bench`" + (" --fast (fewer repeats)" if fast else "") + ".\n",
            "Machine: " + "; ".join(f"{k} {v}" for k, v in info.items()) + ".\n",
            markdown_table(["benchmark", "measured", "unit", "target", "met"],
                           [[r[0], float(r[1]), r[2], r[3], r[4]] for r in rows])]
    path = Path(out) if out else figures_dir() / "benchmarks.md"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(text))
    log(f"wrote {path}")
    return path
