"""Thread scheduling (dsam_companion.sched): a policy or CPU set applies to the calling thread
only, and the NMPC's worker thread runs time-shared on its own CPUs whatever its creator runs."""

from __future__ import annotations

import os
import threading
import warnings

import pytest

from dsam_companion.config import ParameterWarning, load_controller, load_vehicle
from dsam_companion.control.nmpc import NmpcFF, NmpcReference
from dsam_companion.sched import HELPER_NICE, other_cpus, set_thread_policy

CPUS = sorted(os.sched_getaffinity(0))


def in_thread(fn):
    out = {}

    def run():
        out["value"] = fn()

    t = threading.Thread(target=run)
    t.start()
    t.join()
    return out["value"]


def test_pinning_applies_to_the_calling_thread_only():
    before = os.sched_getaffinity(0)
    problems, seen = in_thread(lambda: (set_thread_policy(0, {CPUS[-1]}), os.sched_getaffinity(0)))
    assert problems == [] and seen == {CPUS[-1]}
    assert os.sched_getaffinity(0) == before  # the main thread is where it was


def test_real_time_priority_is_applied_or_reported():
    def ask():
        problems = set_thread_policy(10)
        return problems, os.sched_getscheduler(0)

    problems, policy = in_thread(ask)
    if problems:  # not permitted here: said so, and the thread runs on as before
        assert "no real-time priority" in problems[0] and policy == os.SCHED_OTHER
    else:
        assert policy == os.SCHED_FIFO


def test_other_cpus():
    if len(CPUS) == 1:
        assert other_cpus({CPUS[0]}) is None
    else:
        assert other_cpus({CPUS[-1]}) == set(CPUS[:-1])


def test_nmpc_worker_runs_time_shared_on_its_cpus():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ParameterWarning)
        vehicle = load_vehicle("sim_nominal")
    nmpc = NmpcFF(vehicle, load_controller("sim"), deadline_s=5.0, worker_cpus={CPUS[0]})
    if not nmpc.codegen:
        pytest.fail("the compiled solver is needed for the worker thread")
    x = nmpc.hover_state()

    def start_from_a_pinned_real_time_thread():
        problems = set_thread_policy(10, {CPUS[-1]})  # (priority: where permitted)
        return nmpc.start(x, NmpcReference.stationary(nmpc, x)).result(), problems

    sol, problems = in_thread(start_from_a_pinned_real_time_thread)
    assert sol.ok
    tid = nmpc.worker_native_id
    assert os.sched_getaffinity(tid) == {CPUS[0]}
    assert os.sched_getscheduler(tid) == os.SCHED_OTHER
    if not problems:  # it inherited SCHED_FIFO: time-shared, with the helper's larger share
        assert os.getpriority(os.PRIO_PROCESS, tid) == HELPER_NICE


def test_a_cpu_that_is_not_there_is_reported_not_fatal():
    missing = max(CPUS) + 64

    def ask():
        before = os.sched_getaffinity(0)
        return set_thread_policy(0, {missing}), before, os.sched_getaffinity(0)

    problems, before, after = in_thread(ask)
    assert len(problems) == 1 and f"CPU [{missing}]" in problems[0]
    assert after == before


_PROBE = """
import json, os, sys, threading, time
from dsam_companion.sched import isolate_thread, pin_process
cpus = sorted(os.sched_getaffinity(0))
stop = threading.Event()
helper = threading.Thread(target=stop.wait, daemon=True)
helper.start()
out = {}
if sys.argv[1] == "isolate":
    out["problems"] = isolate_thread({cpus[-1]})
else:
    out["problems"] = pin_process({cpus[0]})
out["me"] = sorted(os.sched_getaffinity(0))
out["helper"] = sorted(os.sched_getaffinity(helper.native_id))
late = threading.Thread(target=lambda: out.__setitem__("late", sorted(os.sched_getaffinity(0))))
late.start(); late.join()
stop.set()
print(json.dumps(out))
"""


def _probe(mode: str) -> dict:
    import json
    import subprocess
    import sys

    p = subprocess.run([sys.executable, "-c", _PROBE, mode], capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr
    return json.loads(p.stdout.strip().splitlines()[-1])


def test_isolate_thread_moves_every_other_thread_of_the_process_off_its_cpu():
    out = _probe("isolate")
    assert out["problems"] == [] and out["me"] == [CPUS[-1]]
    if len(CPUS) > 1:  # the helper started before, now on the others
        assert out["helper"] == CPUS[:-1]
    assert out["late"] == [CPUS[-1]]  # created by the isolated thread: inherits its CPU (documented)


def test_pin_process_applies_to_every_thread_now_and_later():
    out = _probe("pin")
    assert out["problems"] == [] and out["me"] == out["helper"] == out["late"] == [CPUS[0]]


def test_cpu_wakeup_latency_request_is_held_until_closed_or_reported():
    from dsam_companion.sched import current_cpu_wakeup_latency_us, hold_cpu_wakeup_latency

    assert hold_cpu_wakeup_latency(None) == (None, [])
    with pytest.raises(ValueError, match=">= 0"):
        hold_cpu_wakeup_latency(-1)
    before = current_cpu_wakeup_latency_us()
    req, problems = hold_cpu_wakeup_latency(7)
    if req is None:  # not permitted here (no root, no such device): said so, nothing held
        assert len(problems) == 1 and "/dev/cpu_dma_latency" in problems[0]
        return
    try:
        assert problems == [] and current_cpu_wakeup_latency_us() <= 7
    finally:
        req.close()
        req.close()  # idempotent
    after = current_cpu_wakeup_latency_us()
    assert after == before or (before is not None and before <= 7)  # withdrawn (unless held by another)
