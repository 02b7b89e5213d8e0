"""Operator commands as the companion receives them: COMMAND_LONGs on the ground-station link
(the link passes only frames of allowlisted ground stations), read through the one command
table of :mod:`.gcs`, given to the core, and acknowledged.

Each command is acknowledged (ACCEPTED, DENIED or UNSUPPORTED); an accepted one is reported at
once, refusals at most once per ``REFUSAL_TEXT_PERIOD_S`` (a summary with the newest reason): a
flood of refused commands costs one STATUSTEXT a second, on the ground-station link only.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

from ..io.mavlink import dialect
from .gcs import operator_command
from .statemachine import Command, Severity

REFUSAL_TEXT_PERIOD_S = 1.0  # at most one refusal STATUSTEXT per second (a summary of the others)


class OperatorInput:
    """``handle(msgs)``: the ground-station link's new frames. ``execute(cmd) -> (ok, why)``
    runs a command (the core at the current FC time), ``say(text, severity)`` sends a
    STATUSTEXT to the ground station, ``after()`` runs after each command (the state change
    announced at once)."""

    def __init__(
        self,
        link,
        execute: Callable[[Command], tuple[bool, str]],
        say: Callable[[str, int], None],
        after: Callable[[], None],
    ):
        self.link = link
        self.execute, self.say, self.after = execute, say, after
        self._refusals = 0  # commands refused since the last refusal STATUSTEXT
        self._refusal_text = ""
        self._next_refusal_text_s = -math.inf

    def handle(self, msgs) -> None:
        for m in msgs:
            if m.get_msgId() != dialect.MAVLINK_MSG_ID_COMMAND_LONG:
                continue
            if m.target_system not in (0, self.link.params.identity.system_id):
                continue
            cmd = operator_command(m.command, m.param1)
            if cmd is None:
                self._ack(m, dialect.MAV_RESULT_UNSUPPORTED)
                self._refused(f"command {m.command} not supported")
                continue
            ok, why = self.execute(cmd)
            self._ack(m, dialect.MAV_RESULT_ACCEPTED if ok else dialect.MAV_RESULT_DENIED)
            if ok:
                self.say("accepted: " + why, Severity.INFO)
            else:
                self._refused(why)
            self.after()
        self._flush_refusals()

    def _refused(self, why: str) -> None:
        self._refusals += 1
        self._refusal_text = why

    def _flush_refusals(self) -> None:
        now = time.monotonic()
        if not self._refusals or now < self._next_refusal_text_s:
            return
        n, self._refusals = self._refusals, 0
        more = f" ({n} commands refused in the last {REFUSAL_TEXT_PERIOD_S:g} s)" if n > 1 else ""
        self.say("refused: " + self._refusal_text + more, Severity.WARNING)
        self._next_refusal_text_s = now + REFUSAL_TEXT_PERIOD_S

    def _ack(self, m, result: int) -> None:
        self.link.send_command_ack(
            m.command, result, target_system=m.get_srcSystem(), target_component=m.get_srcComponent()
        )
