"""The compiled library's own worker thread (codegen.NativeWorker)."""

from __future__ import annotations

import sys
import time
from importlib import resources

import casadi as ca
import numpy as np
import pytest

from dsam_companion import codegen
from dsam_companion.codegen import CodegenError, compile_cached


def _heavy(name: str) -> ca.Function:
    """A function that takes a millisecond or so: 2000 unrolled steps of a nonlinear map."""
    x = ca.SX.sym("x", 8)
    a = ca.SX.sym("a")
    y = x
    for k in range(250):
        y = ca.sin(y) * a + ca.cos(y[::-1]) * (1.0 + 1e-3 * k)
    return ca.Function(name, [x, a], [y, ca.sumsqr(y)])


@pytest.fixture(scope="module")
def compiled(tmp_path_factory):
    return compile_cached(_heavy("worker_check"), directory=tmp_path_factory.mktemp("cache"), worker=True)


def _bound(lib):
    x, a = np.linspace(0.1, 0.8, 8), np.array([0.7])
    y, s = np.zeros(8), np.zeros(1)
    return lib.bind([x, a], [y, s]), (x, a), (y, s)


@pytest.fixture(scope="module")
def slow(tmp_path_factory):
    """A function with a loop in its generated code: tens of milliseconds a call."""
    x = ca.SX.sym("x", 8)
    a = ca.SX.sym("a")
    step = ca.Function("slow_step", [x, a], [ca.sin(x) * a + ca.cos(x[::-1])])
    n = 400_000
    xs, as_ = ca.MX.sym("x", 8), ca.MX.sym("a")
    fn = ca.Function("slow_check", [xs, as_], [step.fold(n)(xs, ca.repmat(as_, 1, n))])
    return compile_cached(fn, directory=tmp_path_factory.mktemp("cache"), worker=True)


def _bound_one(lib):
    x, a = np.linspace(0.1, 0.8, 8), np.array([0.7])
    y = np.zeros(8)
    return lib.bind([x, a], [y]), (x, a), (y,)


def test_the_worker_computes_what_the_synchronous_call_computes(compiled):
    call, (x, a), (y, s) = _bound(compiled)
    assert call() == 0
    want_y, want_s = y.copy(), s.copy()
    y[:] = 0.0
    s[:] = 0.0
    w = compiled.worker(call)
    try:
        w.submit()
        assert w.wait(None)
        rc, t0, t1, cpu = w.result()
        assert rc == 0 and t1 >= t0 > 0.0 and cpu >= 0.0
        assert t0 <= time.perf_counter()  # the same clock as perf_counter (CLOCK_MONOTONIC)
        np.testing.assert_array_equal(y, want_y)
        np.testing.assert_array_equal(s, want_s)
        # new inputs, same buffers: a second call sees them
        x[:] = np.linspace(-0.5, 0.5, 8)
        call()
        want_y = y.copy()
        y[:] = 0.0
        w.submit()
        assert w.wait(5.0) and w.done()
        np.testing.assert_array_equal(y, want_y)
    finally:
        w.close()


def test_the_worker_never_needs_the_gil(compiled):
    """While this thread holds the GIL (pure Python spinning, with a GIL switch interval of 10 s:
    a Python thread waiting for the GIL would wait that long), the worker still finishes."""
    call, _, _ = _bound(compiled)
    w = compiled.worker(call)
    old = sys.getswitchinterval()
    try:
        sys.setswitchinterval(10.0)
        t_end = time.perf_counter() + 3.0
        w.submit()
        finished = False
        while time.perf_counter() < t_end:
            if w.done():
                finished = True
                break
        assert finished, "the worker did not finish while the GIL was held"
    finally:
        sys.setswitchinterval(old)
        w.close()


def test_a_busy_worker_refuses_a_second_call_and_close_is_final(slow):
    call, _, _ = _bound_one(slow)
    w = slow.worker(call)
    w.submit()
    with pytest.raises(RuntimeError, match="still running"):  # a call of tens of milliseconds
        w.submit()
    w.close()  # waits for the call in flight
    w.close()  # idempotent
    with pytest.raises(RuntimeError, match="closed"):
        w.done()
    with pytest.raises(RuntimeError, match="closed"):
        w.submit()


def test_wait_times_out_and_reports_not_done(slow):
    call, _, (y,) = _bound_one(slow)
    w = slow.worker(call)
    try:
        assert w.wait(0.05)  # nothing submitted: done at once
        t = time.perf_counter()
        w.submit()
        assert not w.wait(0.002)  # still running
        assert not w.done()
        assert w.wait(None) and w.done()
        took = time.perf_counter() - t
        assert took > 0.002 and np.all(np.isfinite(y)) and np.any(y != 0.0)
    finally:
        w.close()


def test_a_library_compiled_without_a_worker_says_so(tmp_path):
    lib = compile_cached(_heavy("no_worker_check"), directory=tmp_path)
    call, _, _ = _bound(lib)
    with pytest.raises(CodegenError, match="without a worker"):
        lib.worker(call)


def test_the_worker_c_source_is_package_data():
    """The worker thread's C source ships with the package and is appended as read."""
    res = resources.files("dsam_companion").joinpath(codegen.WORKER_C_RESOURCE)
    assert res.is_file()
    src = res.read_text(encoding="utf-8")
    assert "pthread_create" in src and "NAME_worker_t" in src
    assert codegen.worker_source() == "\n" + src
