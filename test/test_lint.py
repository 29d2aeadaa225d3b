"""Lint gate: ruff (pycodestyle, pyflakes, pydocstyle/pep257, isort rules) over the project.

ruff replaces ament_flake8/ament_pep257 here; its rule set lives in ``ruff.toml``.
"""

from __future__ import annotations

import pathlib
import subprocess
import sys
import tomllib

REPO = pathlib.Path(__file__).resolve().parent.parent
RUFF = pathlib.Path(sys.executable).parent / "ruff"
TARGETS = ("emps_control", "emps_plant_sim", "test", "benchmarks", "launch", "setup.py")


def _ruff(*args: str, stdin: str | None = None) -> subprocess.CompletedProcess:
    assert RUFF.is_file(), f"ruff is not installed next to {sys.executable}"
    return subprocess.run(
        [str(RUFF), "check", "--no-cache", *args],
        cwd=REPO,
        input=stdin,
        stdin=None if stdin is not None else subprocess.DEVNULL,
        capture_output=True,
        text=True,
        timeout=300,
    )


def test_config_selects_the_project_rules():
    """ruff.toml holds the agreed line length, target and rule families."""
    config = tomllib.loads((REPO / "ruff.toml").read_text(encoding="utf-8"))
    assert config["line-length"] == 100
    assert config["target-version"] == "py311"
    assert {"E", "F", "W", "D", "I"} <= set(config["lint"]["select"])
    assert config["lint"]["pydocstyle"]["convention"] == "pep257"


def test_config_is_in_force():
    """A docstring-less function in the package is reported (so D rules apply there)."""
    probe = '"""Probe module."""\n\n\ndef probe():\n    return 1\n'
    result = _ruff("--stdin-filename", "emps_control/lint_probe.py", "-", stdin=probe)
    assert result.returncode == 1, result.stdout + result.stderr
    assert "D103" in result.stdout, result.stdout


def test_ruff_clean():
    """Every linted path passes; the findings are printed on failure."""
    targets = [name for name in TARGETS if (REPO / name).exists()]
    result = _ruff(*targets)
    report = f"ruff check {' '.join(targets)}:\n{result.stdout}{result.stderr}"
    assert result.returncode == 0, report
