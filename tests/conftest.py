"""Shared fixtures. Tests run against the emulator; ``--port URL`` adds a real robot."""

from __future__ import annotations

import threading

import pytest
from hypothesis import HealthCheck, settings

# CI runs the suite once on a small shared machine: how long one example takes is not what
# a property test checks, so no per-example deadline and no too_slow health check (both
# fail at random under load). Tests' own @settings still set max_examples.
settings.register_profile("p3dx", deadline=None, suppress_health_check=[HealthCheck.too_slow])
settings.load_profile("p3dx")


# Workers when pytest-xdist (the ``test`` extra) is installed and ``-n`` is not given: most
# of the suite waits on subprocesses, ptys and the emulator's real-time clock, so two workers
# nearly halve it even on two cores. ``-n 0`` runs it in one process.
WORKERS = 2


@pytest.hookimpl(tryfirst=True)
def pytest_cmdline_main(config: pytest.Config) -> None:
    """Default to ``-n 2`` (README's ``python -m pytest -q`` stays the one command).

    Runs before xdist's own hook, which turns ``numprocesses`` into workers. Not in a
    worker, not with ``--pdb`` or ``--trace`` (a worker has no terminal to debug on), ``-s``
    or ``--setup-show``/``--setup-plan``/``--setup-only`` (a worker's output would not
    reach the terminal) or ``--collect-only``, not when ``-n``/``--dist``/``--tx`` were
    given, and not without xdist (``-p no:xdist``, or a venv without the extra).
    """
    import os

    if not config.pluginmanager.hasplugin("xdist") or os.environ.get("PYTEST_XDIST_WORKER"):
        return
    opt = config.option
    here = (opt.usepdb, opt.trace, opt.collectonly, opt.capture == "no", opt.setupshow,
            opt.setupplan, opt.setuponly)  # fmt: skip
    if hasattr(config, "workerinput") or any(here):
        return
    if opt.numprocesses is None and opt.dist == "no" and not opt.tx:
        opt.numprocesses = WORKERS


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Files with a test marked ``slow`` run first, so that under xdist none of those starts
    last and sets the suite's tail alone. A stable sort by file: each file's tests stay
    together and in order (module fixtures are made once), the order is otherwise kept."""
    slow = {item.path for item in items if item.get_closest_marker("slow") is not None}
    items.sort(key=lambda item: item.path not in slow)


def pytest_addoption(parser: pytest.Parser) -> None:
    parser.addoption(
        "--port", default=None, help="a real robot's URL, e.g. /dev/ttyUSB0 (hardware tests)"
    )


@pytest.fixture
def hardware_port(request: pytest.FixtureRequest) -> str:
    port = request.config.getoption("--port")
    if not port:
        pytest.skip("no --port given: hardware test")
    return str(port)


@pytest.fixture(autouse=True)
def no_leaked_threads():
    """Fail a test that leaves a non-daemon or p3dx-named thread running."""
    before = set(threading.enumerate())
    yield
    deadline = 5.0  # threads joined with a timeout may end late on a busy machine
    import time

    end = time.monotonic() + deadline
    while True:
        leaked = [
            t
            for t in threading.enumerate()
            if t not in before and t.is_alive() and t.name.startswith("p3dx")
        ]
        if not leaked or time.monotonic() > end:
            break
        time.sleep(0.02)
    assert not leaked, f"threads leaked: {[t.name for t in leaked]}"


@pytest.fixture(autouse=True, scope="session")
def default_signal_dispositions():
    """The suite assumes SIGINT and SIGQUIT have their usual dispositions.

    A shell starts a background job (``(trap '' INT; pytest ...) &``, ``nohup``) with SIGINT
    (and SIGQUIT, SIGHUP) ignored, and the product deliberately keeps an inherited "ignore"
    (controller.loop.SignalGuard: the user asked for it). Tests that send these signals to
    this process or to a child they start must not depend on how pytest was launched, so
    for the session SIGINT raises KeyboardInterrupt (as in a foreground Python) and SIGQUIT
    and SIGHUP are at their defaults; children inherit defaults from that. The product's
    keeping of an ignored signal is tested on its own (tests/test_safety_fatal_signals.py).
    """
    import signal

    if threading.current_thread() is not threading.main_thread():
        yield
        return
    wanted = {signal.SIGINT: signal.default_int_handler, signal.SIGQUIT: signal.SIG_DFL,
              signal.SIGHUP: signal.SIG_DFL}  # fmt: skip
    old = {}
    for sig, handler in wanted.items():
        if signal.getsignal(sig) is signal.SIG_IGN:
            old[sig] = signal.signal(sig, handler)
    yield
    for sig, handler in old.items():
        signal.signal(sig, handler)


@pytest.fixture(autouse=True)
def no_user_config(tmp_path_factory: pytest.TempPathFactory, monkeypatch: pytest.MonkeyPatch):
    """A config file of the user's (``~/.config/p3dx/config.toml``, ``P3DX_CONFIG``, the
    ``P3DX_*`` variables) never changes what a test runs; subprocesses inherit this."""
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path_factory.mktemp("xdg")))
    for name in ("P3DX_CONFIG", "P3DX_PORT", "P3DX_BAUD"):
        monkeypatch.delenv(name, raising=False)
    yield
