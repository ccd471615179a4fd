import subprocess
import sys

import nbformat
import pytest

from tdcr_lib import report, runner


def _notebook(path, cells):
    nb = nbformat.v4.new_notebook()
    nb.cells = [nbformat.v4.new_code_cell(c) for c in cells]
    nbformat.write(nb, path)


def test_study_notebooks_in_order(tmp_path):
    for name in ("02_b.ipynb", "01_a.ipynb", "scratch.ipynb", "10_c.ipynb"):
        _notebook(tmp_path / name, ["1"])
    assert [p.name for p in runner.study_notebooks(tmp_path)] == ["01_a.ipynb", "02_b.ipynb", "10_c.ipynb"]
    _notebook(tmp_path / "01_dup.ipynb", ["1"])
    with pytest.raises(runner.ReproduceError, match="01"):
        runner.study_notebooks(tmp_path)


def test_failure_names_notebook_and_cell(tmp_path):
    path = tmp_path / "01_broken.ipynb"
    _notebook(path, ["x = 1", "import os\nassert os.environ['TDCR_FAST'] == '1'", "raise ValueError('boom 42')"])
    with pytest.raises(runner.ReproduceError, match=r"01_broken.ipynb: cell 2 .*ValueError: boom 42"):
        runner.run_notebook(path, out_dir=tmp_path / "out", log=lambda *a: None)


def test_a_kernel_that_dies_at_start_is_replaced(tmp_path, monkeypatch):
    """A kernel that dies before its first reply (several starting at once on a loaded machine)
    is replaced by a fresh one, logged, and the notebook runs whole; one that never starts
    gives an error naming the notebook after ``KERNEL_START_TRIES`` tries."""
    from contextlib import contextmanager

    from nbclient import NotebookClient

    path = tmp_path / "01_ok.ipynb"
    _notebook(path, ["x = 6 * 7", "print(x)"])
    real, calls = NotebookClient.setup_kernel, []

    @contextmanager
    def flaky(self, **kw):
        calls.append(1)
        if len(calls) == 1:
            raise RuntimeError("Kernel died before replying to kernel_info")
        with real(self, **kw):
            yield

    monkeypatch.setattr(NotebookClient, "setup_kernel", flaky)
    lines = []
    out = runner.run_notebook(path, out_dir=tmp_path / "out", log=lines.append)
    assert len(calls) == 2 and "kernel did not start" in lines[0] and "(2/3)" in lines[0]
    assert nbformat.read(out, as_version=4).cells[1].outputs[0]["text"] == "42\n"

    @contextmanager
    def dead(self, **kw):
        calls.append(1)
        raise RuntimeError("Kernel died before replying to kernel_info")
        yield

    monkeypatch.setattr(NotebookClient, "setup_kernel", dead)
    calls.clear()
    with pytest.raises(runner.ReproduceError, match=r"01_ok.ipynb: the notebook's kernel did not start \(3 tries"):
        runner.run_notebook(path, out_dir=tmp_path / "out", log=lambda *a: None)
    assert len(calls) == runner.KERNEL_START_TRIES == 3


def test_fast_mode_values(monkeypatch):
    monkeypatch.setenv("TDCR_FAST", "1")
    assert report.fast_mode()
    monkeypatch.setenv("TDCR_FAST", "0")
    assert not report.fast_mode()
    monkeypatch.setenv("TDCR_FAST", "maybe")
    with pytest.raises(ValueError, match="TDCR_FAST"):
        report.fast_mode()


def test_sections_assemble_in_order(tmp_path, monkeypatch):
    monkeypatch.setenv("TDCR_FIGURES", str(tmp_path))
    report.write_section("02_second", "## Two\n")
    report.write_section("01_first", "## One\n")
    text = report.assemble_results("test").read_text()
    assert text.index("## One") < text.index("## Two")
    assert "Mode: test" in text


def test_cli_help():
    out = subprocess.run([sys.executable, "-m", "tdcr_lib", "--help"], capture_output=True, text=True)
    assert out.returncode == 0 and "reproduce" in out.stdout and "bench" in out.stdout


def test_cli_trains_every_ablation_row_of_the_recipe():
    """`train --ablation` offers every row of the lab recipe's ablation table, and names them
    when given one it does not know."""
    from tdcr_lib.control.control_lab import ABLATIONS

    cmd = [sys.executable, "-m", "tdcr_lib", "train", "control_node", "--variant", "lab", "--ablation"]
    out = subprocess.run([*cmd, "no_such_row"], capture_output=True, text=True)
    assert out.returncode == 2 and "invalid choice: 'no_such_row'" in out.stderr
    assert all(f"'{name}'" in out.stderr for name in ABLATIONS)


def test_lab_candidates_paper_and_twin_need_the_selection_set():
    """`lab-candidates --paper` and `--twin` score on the selection seeds: without `--selection`
    they stop before any run, naming the flag."""
    for flag in ("--paper", "--twin"):
        cmd = [sys.executable, "-m", "tdcr_lib", "lab-candidates", flag, "shipped"]
        out = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
        assert out.returncode == 1 and f"{flag} scores on the selection set's seeds" in out.stderr, out.stderr


def test_demo_animation_is_one_twin_run(tmp_path):
    from PIL import Image

    from tdcr_lib.experiments.animation import demo_animation

    path = demo_animation(tmp_path / "demo.gif", steps=6, every=2)
    with Image.open(path) as im:
        assert im.n_frames == 3 and im.size[0] > 2 * im.size[1]
    assert path.stat().st_size < 2e6


def test_publish_outputs_keeps_what_a_reader_needs(tmp_path):
    from tdcr_lib.report import repo_root

    path = tmp_path / "01_pub.ipynb"
    _notebook(path, ["from tdcr_lib.report import repo_root\nprint(repo_root() / 'figures' / 'x.png')", "6 * 7"])
    src = nbformat.read(path, as_version=4)
    src.metadata["jupytext"] = {"formats": "ipynb,py:percent"}
    nbformat.write(src, path)
    executed = runner.run_notebook(path, out_dir=tmp_path / "out", log=lambda *a: None)
    runner.publish_outputs(executed, path)
    nb = nbformat.read(path, as_version=4)
    assert nb.metadata["jupytext"] == {"formats": "ipynb,py:percent"}
    assert nb.cells[0].outputs[0]["text"].strip() == "figures/x.png"
    assert str(repo_root()) not in path.read_text()
    assert nb.cells[1].outputs[0]["data"]["text/plain"] == "42"
    assert all("execution" not in c.metadata for c in nb.cells)
    _notebook(path, ["1"])  # the source changed under the run: refused
    with pytest.raises(runner.ReproduceError, match="changed while it ran"):
        runner.publish_outputs(executed, path)


def test_lane_order_longest_first():
    from pathlib import Path

    nbs = [Path(f"0{i}_x.ipynb") for i in range(1, 5)]
    last = {"01_x.ipynb": 5.0, "03_x.ipynb": 300.0, "04_x.ipynb": 20.0}
    assert [p.name[:2] for p in runner.lane_order(nbs, last)] == ["03", "04", "01", "02"]
    assert runner.lane_order(nbs, {}) == nbs
    assert 1 <= runner.default_jobs(6) <= 6 and runner.default_jobs(1) == 1


def test_lanes_run_in_parallel_and_report_failures(tmp_path, monkeypatch):
    """Two lanes, two notebooks in child processes with one thread each; a failing notebook's
    error names it, and the other still finishes."""
    monkeypatch.setenv("TDCR_FIGURES", str(tmp_path / "fig"))
    ok, bad = tmp_path / "01_ok.ipynb", tmp_path / "02_bad.ipynb"
    _notebook(ok, ["import os, time\nassert os.environ['OMP_NUM_THREADS'] == '1'", "time.sleep(1)"])
    _notebook(bad, ["raise ValueError('lane boom 7')"])
    with pytest.raises(runner.ReproduceError, match=r"02_bad.ipynb: cell 0 .*lane boom 7"):
        runner._run_lanes([ok, bad], 2, True, log=lambda *a: None, logs=tmp_path / "logs")
    times = runner._run_lanes([ok], 2, True, log=lambda *a: None, logs=tmp_path / "logs")
    assert (tmp_path / "logs" / "02_bad.log").exists()  # the lanes' logs go where they are told
    assert times["01_ok.ipynb"]["seconds"] > 0.9
    monkeypatch.setattr(runner.os, "cpu_count", lambda: 2)
    path = runner._write_times("fast", "abc", 2, times, 3.0)
    assert "01_ok.ipynb" in path.read_text() and runner._last_times("fast") == {
        "01_ok.ipynb": times["01_ok.ipynb"]["seconds"]
    }


def test_one_lane_records_the_kernels_threads(monkeypatch):
    """``--jobs 1`` records the threads the notebook kernels inherit: ``OMP_NUM_THREADS`` when
    it is set (a reproduce run at one thread on a 2-core machine once said 2), else the cores."""
    monkeypatch.setattr(runner.os, "cpu_count", lambda: 4)
    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    assert runner._kernel_threads() == 1
    for bad in ("", "zero", "0", "-2"):
        monkeypatch.setenv("OMP_NUM_THREADS", bad)
        assert runner._kernel_threads() == 4
    monkeypatch.delenv("OMP_NUM_THREADS")
    assert runner._kernel_threads() == 4
