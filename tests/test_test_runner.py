"""The suite's default of two pytest-xdist workers (tests/conftest.py) stays out of the way
of the options that need the one process at the terminal: a debugger (``--trace``) and the
reports of what is set up (``--setup-plan``, ``--setup-show``), which a worker never shows."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

pytest.importorskip("xdist")


def _pytest(*argv: str, stdin: str = "") -> str:
    """``python -m pytest ARGV`` on one quick test, as a user runs it (not as a worker)."""
    env = {
        k: v for k, v in os.environ.items() if not k.startswith(("PYTEST_XDIST", "PYTEST_ADDOPTS"))
    }
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(ROOT), env.get("PYTHONPATH")]))
    proc = subprocess.run(
        [sys.executable, "-m", "pytest", "-p", "no:cacheprovider", *argv, "-k", "converters",
         "tests/test_track_options.py"],
        cwd=ROOT, env=env, input=stdin, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    return proc.stdout + proc.stderr


def test_default_is_two_workers() -> None:
    assert "2 workers [1 item]" in _pytest()


@pytest.mark.parametrize("option", ["--setup-plan", "--setup-show"])
def test_setup_reports_reach_the_terminal(option: str) -> None:
    out = _pytest(option)
    assert "SETUP    F no_user_config" in out and "workers" not in out, out


def test_trace_stops_in_the_debugger() -> None:
    out = _pytest("--trace", stdin="c\n")
    assert "(Pdb)" in out and "1 passed" in out and "workers" not in out, out
