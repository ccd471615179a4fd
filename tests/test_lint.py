"""ruff, the linter and formatter configured in pyproject.toml, finds nothing: the package, the
tests and the notebooks' jupytext sources are lint-clean and formatted."""

import subprocess
import sys

from tdcr_lib.report import repo_root


def _ruff(*args):
    return subprocess.run(
        [sys.executable, "-m", "ruff", *args], cwd=repo_root(), capture_output=True, text=True, timeout=120
    )


def test_ruff_check_is_clean():
    out = _ruff("check", "--output-format", "concise", ".")
    assert out.returncode == 0, out.stdout + out.stderr


def test_ruff_format_is_applied():
    out = _ruff("format", "--check", ".")
    assert out.returncode == 0, out.stdout + out.stderr
