"""How the suite shares the machine between its test workers (``pytest -n 2``).

A module's own module-scoped fixture (a loopback flight, a built NMPC) is computed once: the
tests that use it are sent to one worker together (an ``xdist_group`` named after the module),
where ``--dist loadgroup`` would otherwise spread them and each worker fly it again.

A real-time flight runs alone on the machine, and again if it fails.

The real-time tests (``pytest.mark.xdist_group("realtime")``: SITL, flight controller and
companion as processes at 500 Hz, timed from outside) share one worker (pyproject:
``--dist loadgroup``), and the other worker waits while one of them runs: on a 2-core machine
another worker's NMPC flights beside them make the vehicle's processes miss their frames, and
the flight then shows the machine's load instead of what the test asks. Each test takes a
file lock for its whole run (setup, call, teardown, so a module-scoped flight fixture is
inside it): shared for any test, exclusive for a real-time one. Without xdist (one process)
the lock is free and costs nothing.

Alone or not, a shared virtual machine's host sometimes takes its CPUs for a second: a
companion's ticks are then late for 0.5-1 s (90-100 % of 2 ms deadlines missed, its NMPC
solves several times slower), and a flight can fail for it that passes on every other run. A
real-time test that fails is flown again, twice at most (``pytest-rerunfailures``, in the test
extra); a fault of the software fails every run, and a rerun is shown in the summary (``R``).
The rate seen on such a day: one flight in three of ``tools/failsafe_times.py``'s third, alone.
"""

from __future__ import annotations

import fcntl
import os
import tempfile
from pathlib import Path

import pytest

REALTIME_GROUP = "realtime"


def _is_realtime(item: pytest.Item) -> bool:
    return any(
        (m.args[:1] or (m.kwargs.get("name"),))[0] == REALTIME_GROUP for m in item.iter_markers("xdist_group")
    )


def _module_group(item: pytest.Item) -> str | None:
    module = item.nodeid.split("::", 1)[0]
    info = getattr(item, "_fixtureinfo", None)
    for defs in info.name2fixturedefs.values() if info is not None else ():
        if defs and defs[-1].scope in ("module", "class") and defs[-1].baseid == module:
            return module
    return None


REALTIME_RERUNS = 2


def pytest_collection_modifyitems(config, items):
    rerun = config.pluginmanager.hasplugin("rerunfailures")
    for item in items:
        if rerun and _is_realtime(item):
            item.add_marker(pytest.mark.flaky(reruns=REALTIME_RERUNS))
        if next(item.iter_markers("xdist_group"), None) is None and (group := _module_group(item)):
            item.add_marker(pytest.mark.xdist_group(group))


def _lock_path() -> Path:
    run = os.environ.get("PYTEST_XDIST_TESTRUNUID", f"solo-{os.getpid()}")
    return Path(tempfile.gettempdir()) / f"dsam-tests-{run}.lock"


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    fd = os.open(_lock_path(), os.O_RDWR | os.O_CREAT, 0o600)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX if _is_realtime(item) else fcntl.LOCK_SH)
        yield
    finally:
        os.close(fd)  # releases the lock
