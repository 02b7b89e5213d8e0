"""When a scheme's NMPC runs and which plan, and which of its states, a tick flies.

Ticks are counted on the frame clock, k = round((t_s - t_0) f_inner) with t_0 the first tick after
a reset, so a caller that skips a frame (the companion when it is late) keeps the NMPC cadence,
the plan ages and the servo-goal times in time. The NMPC is solved on the first tick of each
NMPC period (ticks 0, n, 2n, ... when none is skipped; n = inner_rate / nmpc_rate).

:class:`~dsam_companion.config.experiment.PlanSchedule` chooses when its plan is flown:

* default: the solve runs inside the tick and its plan is used in that same tick;
* ``after_command``: the NMPC tick's command comes from the plan in use, and the solve, from that
  tick's state, runs in ``Scheme.finish_tick`` once the command is out; the new plan is flown
  from the next tick on, indexed from the tick whose state it started from;
* ``delay_ticks`` = d > 1: ``finish_tick`` only starts the step (on the solver's worker thread)
  and the plan is taken at the start of tick k + d, waited for if need be (``wait_for_plan``:
  lockstep flights repeat exactly) or, without waiting, at the first tick that finds it done.
  So that such a plan is flown as a delay-1 plan would be, its x0 is the state of tick k
  predicted d - 1 ticks ahead (:func:`predict_state`), its reference is read at that time and its
  age counts from tick k + d - 1.

The very first solve after a reset always runs in the tick (there is no plan yet).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..config.controller import SchemeKind
from ..config.experiment import PlanSchedule
from ..model.state import X_ETA, X_ETA_DOT, X_OMEGA, X_POS, X_QUAT, X_VEL
from .indi import VirtualInputs
from .tilt import quat_from_rotvec, quat_mul


@dataclass(frozen=True)
class PlanJob:
    """A solve whose plan is not flown yet: its result (waits), whether it is done, the tick its
    plan is indexed from and its x0."""

    result: Callable[[], Any]
    done: Callable[[], bool]
    tick: int
    x0: np.ndarray


class PlanClock:
    """The frame clock, the NMPC cadence, the deferred solve and the background job of one
    scheme (module doc)."""

    def __init__(self, schedule: PlanSchedule, inner_rate_hz: float, ticks_per_nmpc: int):
        self.schedule = schedule
        self.inner_rate_hz = inner_rate_hz
        self.ticks_per_nmpc = ticks_per_nmpc
        self.job: PlanJob | None = None
        self.reset()

    def reset(self) -> None:
        """Forget time and the plan's tick; a background solve in flight is let end, its plan dropped."""
        self.t0_s: float | None = None
        self.last_solve_k: int | None = None
        self.plan_tick = 0  # the tick whose state the plan in use starts from
        self.pending = None  # (t_s, ControlInput, wrench estimate, tick) of a deferred solve
        if self.job is not None:
            self.job.result()
        self.job = None

    def frame_tick(self, t_s: float) -> int:
        """k of the tick at ``t_s`` (the first tick after a reset is 0)."""
        if self.t0_s is None:
            self.t0_s = t_s
        return int(round((t_s - self.t0_s) * self.inner_rate_hz))

    def job_due(self, k: int) -> bool:
        """Tick k flies the background job's plan (waiting for it under ``wait_for_plan``)."""
        job = self.job
        return job is not None and k > job.tick and (self.schedule.wait_for_plan or job.done())

    def take_job(self) -> PlanJob:
        job, self.job = self.job, None
        return job

    def solve_due(self, k: int) -> bool:
        """Tick k is the first of its NMPC period (then it counts as the last solve's tick)."""
        n = self.ticks_per_nmpc
        due = self.last_solve_k is None or k // n > self.last_solve_k // n
        if due:
            self.last_solve_k = k
        return due

    def defers(self, solve_due: bool, have_plan: bool) -> bool:
        """The due solve runs after the command (there is a plan to command from meanwhile)."""
        return solve_due and self.schedule.after_command and have_plan

    def lead_ticks(self, deferred: bool) -> int:
        """Ticks from a deferred solve's tick to the one before its plan is first flown."""
        return self.schedule.delay_ticks - 1 if deferred else 0


def planned_joint_goal(
    x_traj: np.ndarray, age_ticks: int, inner_rate_hz: float, step_s: float, lead_stages: float
):
    """The joint angles of the plan one inner period plus ``lead_stages`` NMPC steps after tick
    ``age_ticks`` of the plan, interpolated linearly between its states."""
    x = x_traj
    a = (age_ticks + 1) / (inner_rate_hz * step_s) + lead_stages
    i = min(int(a), len(x) - 2)
    a = min(a - i, 1.0)
    return (1.0 - a) * x[i, X_ETA] + a * x[i + 1, X_ETA]


def predict_state(kind: SchemeKind, x: np.ndarray, dt_s: float, vi: VirtualInputs) -> np.ndarray:
    """x (17,) advanced by ``dt_s`` with the accelerations the inner loops are making the vehicle
    follow: the plan's angular acceleration where an attitude INDI tracks it, its base acceleration
    where the position INDI tracks it; every other rate held (the servo-driven joints, a base no
    loop tracks). Attitude on SO(3)."""
    h = 0.5 * dt_s * dt_s
    out = x.copy()
    out[X_POS] += dt_s * x[X_VEL]
    out[X_ETA] += dt_s * x[X_ETA_DOT]
    if kind.has_position_indi:
        out[X_POS] += h * vi.v_dot_world
        out[X_VEL] += dt_s * vi.v_dot_world
    if not kind.has_attitude_indi:
        out[X_QUAT] = quat_mul(x[X_QUAT], quat_from_rotvec(dt_s * x[X_OMEGA]))
    else:
        out[X_QUAT] = quat_mul(x[X_QUAT], quat_from_rotvec(dt_s * x[X_OMEGA] + h * vi.omega_dot_body))
        out[X_OMEGA] += dt_s * vi.omega_dot_body
    return out
