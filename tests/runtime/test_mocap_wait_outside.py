"""A lockstep companion waits for the mocap frame the SITL announced; garbage poses numbered 0
(which a receiver could take for a restarted publisher) must never make it wait for a frame
that has already come. Seen from outside: ``dsam-companion fly --lockstep`` and
``dsam-sitl --clock lockstep`` as processes, our own Zenoh attacker (``sitl/adversary.py``)
putting such poses on the companion's mocap key at 200/s while the companion is ready on the
ground, once the genuine frame numbers are past the receiver's restart gap: no mocap wait runs
into its timeout, and the companion stays ready."""

from __future__ import annotations

import time

import pytest

from dsam_companion.config.mocap import load_mocap
from dsam_companion.runtime.statemachine import State
from sitl import adversary as adv

from .test_fc_clock_outside import _Pair, _stat

pytestmark = pytest.mark.xdist_group("realtime")


def test_mocap_garbage_numbered_zero_never_holds_the_lockstep_wait(tmp_path):
    pair = _Pair(tmp_path, lockstep=True)
    mocap = load_mocap(pair.mocap_file)
    att = None
    try:
        assert pair.op.wait_for({State.READY}, 90, pair.alive) is State.READY
        # past the receiver's restart gap (1000 frames at 100 Hz): frame 0 is then far behind
        gap_s = mocap.stream.restart_gap_frames / 100.0
        assert pair.op.pump(120.0, lambda: pair.op.sim_s > gap_s + 2.0, pair.alive), pair.op.sim_s
        att = adv.ZenohAttacker(  # through the SITL's publisher, once it listens
            list(mocap.publisher.listen_endpoints), mocap.key_expr, 200.0, adv.MocapGarbage(kinds=("frame_zero",)),
            seed=5, max_count=10**6, max_s=60.0, name="mocap-frame-zero",
        )  # fmt: skip
        assert att.connected(10.0), "the attacker reached no subscriber"
        deadline = time.monotonic() + 10.0
        while att.observe() is None and time.monotonic() < deadline:
            time.sleep(0.05)
        assert att.observed is not None, "the attacker saw no genuine pose to imitate"
        att.start()
        pair.op.pump(8.0, alive=pair.alive)
        att.stop()
        assert att.sent > 200
        assert pair.alive() and pair.op.state is State.READY, pair.op.texts[-5:]
    finally:
        if att is not None:
            att.close()
        out = pair.close()
    assert _stat(out, "mocap_wait_timeouts") == 0
