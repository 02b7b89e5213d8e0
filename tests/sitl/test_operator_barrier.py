"""The lockstep SITL's operator barrier over real pipes: it runs while released, stops at the
release time and says where (``held <t_us>``), runs on at the next ``run``, lets go for good
when the operator's pipe ends, and ends the run with a clear message when no release comes."""

from __future__ import annotations

import os
import threading

import pytest

from sitl.server import LockstepTimeout, OperatorBarrier


@pytest.fixture
def pipes():
    to_sitl_r, to_sitl_w = os.pipe()
    from_sitl_r, from_sitl_w = os.pipe()
    yield to_sitl_r, to_sitl_w, from_sitl_r, from_sitl_w
    for fd in (to_sitl_r, from_sitl_r, from_sitl_w):
        os.close(fd)
    try:
        os.close(to_sitl_w)
    except OSError:
        pass


def _line(fd: int) -> bytes:
    out = b""
    while not out.endswith(b"\n"):
        out += os.read(fd, 1)
    return out


def test_hold_release_and_the_end_of_the_pipe(pipes):
    to_r, to_w, from_r, from_w = pipes
    barrier = OperatorBarrier(to_r, from_w, timeout_s=10.0)
    held_at = []

    def sim():  # the SITL's loop: a frame every 2 ms, the barrier before each step
        t_us = 0
        while t_us <= 12000:
            assert barrier.hold(t_us * 1e-6, lambda: False)
            held_at.append(t_us)
            t_us += 2000

    th = threading.Thread(target=sim)
    th.start()
    assert _line(from_r) == b"held 0\n"  # nothing runs before the first release
    assert held_at == []
    os.write(to_w, b"run 6000\n")
    assert _line(from_r) == b"held 6000\n"
    assert held_at == [0, 2000, 4000]  # 6000 is not stepped before the next release
    os.write(to_w, b"run 10000\n")
    assert _line(from_r) == b"held 10000\n"
    os.close(to_w)  # the operator is gone: the simulation runs on
    th.join(timeout=10)
    assert not th.is_alive()
    assert held_at == [0, 2000, 4000, 6000, 8000, 10000, 12000]
    assert barrier.holds == 3


def test_no_release_ends_the_run_with_a_message(pipes):
    to_r, _, from_r, from_w = pipes
    barrier = OperatorBarrier(to_r, from_w, timeout_s=0.3)
    with pytest.raises(LockstepTimeout, match="operator did not release the simulation held at t = 0.000 s"):
        barrier.hold(0.0, lambda: False)
    assert os.read(from_r, 64) == b"held 0\n"


def test_a_stop_request_ends_the_hold(pipes):
    to_r, _, _, from_w = pipes
    barrier = OperatorBarrier(to_r, from_w, timeout_s=30.0)
    assert barrier.hold(0.004, lambda: True) is False
