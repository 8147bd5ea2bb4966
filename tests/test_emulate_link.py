"""``p3dx emulate --link PATH``: a fixed name for the pty (the path a ROS launch file or
ARIA's -rp names), made at start, removed at exit, never over a file or a live link."""

from __future__ import annotations

import os
import signal
from pathlib import Path

import pytest
from test_emulator_cli import _start
from testkit import one_line, run_p3dx

pytestmark = pytest.mark.e2e


def test_a_client_connects_through_the_link_and_it_goes_at_exit(tmp_path: Path) -> None:
    link = tmp_path / "robot"
    os.symlink("/dev/pts/nonexistent-stale", link)  # left by an earlier run: replaced
    emu, pty_path = _start("--pty", "--link", str(link))
    try:
        assert os.readlink(link) == pty_path
        done = run_p3dx("info", "--port", str(link), "--sips", "1")
        assert done.returncode == 0 and done.stdout.strip().endswith("READY"), done.stdout
        second = run_p3dx("emulate", "--link", str(link), timeout=60)  # a live link: refused
        assert second.returncode == 2
        assert one_line(second) == (
            f"p3dx emulate: error: --link: {link} points to {pty_path}, which is in use"
        )
        assert os.readlink(link) == pty_path  # untouched
        emu.send_signal(signal.SIGINT)
        assert emu.wait(timeout=30) == 0
        assert emu.stderr is not None and f"{link} -> {pty_path}" in emu.stderr.read()
    finally:
        if emu.poll() is None:
            emu.kill()
            emu.wait()
    assert not os.path.lexists(link)


@pytest.mark.parametrize("case", ["file", "tcp"])
def test_a_bad_link_is_a_usage_error(tmp_path: Path, case: str) -> None:
    path = tmp_path / "robot"
    if case == "file":
        path.write_text("mine")
        args = ["emulate", "--link", str(path)]
        says = f"--link: {path} exists and is not a symlink"
    else:
        args = ["emulate", "--tcp", "127.0.0.1:0", "--link", str(path)]
        says = "--link: for a pty (--pty), not --tcp"
    done = run_p3dx(*args, timeout=60)
    assert done.returncode == 2 and one_line(done) == f"p3dx emulate: error: {says}"
    assert case != "file" or path.read_text() == "mine"
