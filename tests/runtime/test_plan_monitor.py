"""The NMPC plan monitor's fallback reports: one a second at most per cause, a new cause at
once (a solver failing while a loaded machine's late plans are reported is said at once)."""

from __future__ import annotations

from types import SimpleNamespace

from dsam_companion.runtime.health import PlanMonitor


class _Scheme:
    def __init__(self):
        self.n_nmpc_solves = 0
        self.plan = None
        self.nmpc = SimpleNamespace(last_compiled_call_s=1e-3, last_compiled_call_cpu_s=1e-3)

    def solve(self, ok: bool, status: str = "", fallback: str = "shifted"):
        self.n_nmpc_solves += 1
        self.plan = SimpleNamespace(ok=ok, solve_time_s=1e-3, fallback_used=fallback, status_str=status)


def _run(plans):
    texts = []
    mon = PlanMonitor(lambda t, sev, text: texts.append((round(t, 3), text)))
    sch = _Scheme()
    for t, ok, status in plans:
        sch.solve(ok, status)
        mon.check(t, sch)
    return texts


def test_a_new_cause_is_reported_at_once_behind_another_causes_report():
    texts = _run(
        [(0.0, False, "late"), (0.01, True, ""), (0.3, False, "injected"), (0.31, False, "injected")]
    )
    assert texts == [
        (0.0, "NMPC fallback: shifted (late)"),
        (0.3, "NMPC fallback: shifted (injected)"),  # not held until t = 1.0
    ]  # the second injected plan waits for the next second's report


def test_a_failing_solver_is_one_report_a_second():
    plans = [(0.01 * k, False, "injected") for k in range(250)]  # 2.5 s of failing plans at 100 Hz
    texts = _run(plans)
    assert [t for t, _ in texts] == [0.0, 1.0, 2.0]
    assert texts[1][1] == "NMPC fallback: shifted (injected), 100 fallback plans since the last report"


def test_alternating_causes_are_each_reported_once_a_second_at_most():
    plans = [(0.01 * k, False, ("late", "injected")[k % 2]) for k in range(200)]
    texts = _run(plans)
    late = [t for t, x in texts if "(late)" in x]
    injected = [t for t, x in texts if "(injected)" in x]
    assert late[:1] == [0.0] and injected[:1] == [0.01]
    assert len(texts) <= 4, texts  # two causes over 2 s: not a flood
