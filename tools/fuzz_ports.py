"""The long adversarial run: the full attack counts against a SITL + companion loopback, one flight a case.

    python tools/fuzz_ports.py                       # every case, the full counts
    python tools/fuzz_ports.py --cases random,flood  # some of them
    python tools/fuzz_ports.py --scale 0.1           # a tenth of every count (a quick look)

Cases (each a complete flight flown by an outside ground station; the attack starts when the
companion is READY, and the vehicle hovers until every attacker has sent its count):

==========  =======  =====================================================================
case        clock    attack
==========  =======  =====================================================================
random      lockstep 10^5 random datagrams (1..1400 bytes) on each of the ground-station and FC ports
valid-crc   lockstep 2*10^4 valid-CRC frames of random dialect messages from foreign ids, each port
mutated     lockstep 2*10^4 mutated / replayed genuine frames (captured from the flight's own
                     tlogs: the ground station's on its port, the flight controller's on the FC port)
flood       lockstep a 1000/s COMMAND_LONG flood (abort, land, disarm, arm, ...) from system 42
sensor      lockstep DSAM_SENSOR replays and sample times 0 / past / future from the peer's id
mocap       lockstep mocap garbage on the Zenoh pose key
realtime    realtime 2000 junk datagrams/s on the ground-station port, 500/s on the FC port, all flight
==========  =======  =====================================================================

Printed per case: frames sent, crashes (a process that died or exited non-zero), state changes
caused (heartbeat states off the nominal ARMED, TAKEOFF, HOVER, TRAJECTORY, HOVER, LAND,
[TOUCHDOWN], DISARMED), flight completed, the last state the ground station's heartbeats
said (DISARMED after a landing), the companion's tick latency median / p99 and the
fraction of ticks over 2 ms (from its structured log). Exit code 1 if any case misses a target.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout without installing

from dsam_companion.io.dialect.generated import dsam  # noqa: E402
from experiments.attacked_flight import (  # noqa: E402
    NOMINAL,
    AttackedFlight,
    collapse,
    is_nominal_sequence,
    tick_latency,
)
from sitl import adversary as adv  # noqa: E402

LOCAL = "127.0.0.1"
CASES = ("random", "valid-crc", "mutated", "flood", "sensor", "mocap", "realtime")


def state_changes_caused(states: list) -> int:
    """How many heartbeat states after the arm differ from the nominal sequence (0: nominal)."""
    if is_nominal_sequence(states):
        return 0
    seq = collapse(states)
    if adv_state("ARMED") not in seq:
        return len(seq)
    after = seq[seq.index(adv_state("ARMED")) :]
    touchdown = adv_state("TOUCHDOWN")
    after = [s for s in after if touchdown is None or s is not touchdown]
    expected = [*NOMINAL, adv_state("DISARMED")]
    if after == expected[:-1]:
        return 0  # nominal, only the DISARMED heartbeat missing (its own column)
    k = 0
    while k < min(len(after), len(expected)) and after[k] is expected[k]:
        k += 1
    return max(len(after) - k, 1 if after != expected else 0)


def adv_state(name: str):
    from dsam_companion.runtime.statemachine import State

    return getattr(State, name, None)


def _udp(port: int, rate: float, gen, count: int, seed: int, name: str) -> adv.UdpAttacker:
    return adv.UdpAttacker((LOCAL, port), rate, gen, seed=seed, max_count=count,
                           max_s=count / rate * 3 + 60, name=name)  # fmt: skip


def attackers_for(case: str, f: AttackedFlight, scale: float, flood_s: float) -> list:
    n = lambda k: max(1, int(k * scale))  # noqa: E731
    g, c = f.gcs_port, f.fc_port
    if case == "random":
        return [_udp(p, 2000.0, adv.RandomDatagrams(), n(10**5), p, f"random:{w}")
                for p, w in ((g, "gcs"), (c, "fc"))]  # fmt: skip
    if case == "valid-crc":
        return [_udp(p, 1000.0, adv.ValidFrames(), n(2 * 10**4), p, f"valid-crc:{w}")
                for p, w in ((g, "gcs"), (c, "fc"))]  # fmt: skip
    if case == "mutated":
        # genuine frames captured so far: the ground station's (the companion logs what it
        # accepts) and the flight controller's
        gcs_frames = adv.frames_from_tlog(f.out / "companion" / "flight.tlog", source=adv.GCS_ID)
        fc_frames = adv.frames_from_tlog(f.out / "sitl" / "flight.tlog", source=adv.FC_ID)
        if not gcs_frames:  # nothing accepted from the ground station yet: its frames as it encodes them
            gcs_frames = [adv.encode_as(dsam.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3), *adv.GCS_ID, k)
                          for k in range(16)]  # fmt: skip
        return [
            _udp(g, 1000.0, adv.Mutations(gcs_frames[:500]), n(2 * 10**4), 1, "mutated:gcs"),
            _udp(c, 1000.0, adv.Mutations(fc_frames[:2000]), n(2 * 10**4), 2, "mutated:fc"),
        ]
    if case == "flood":
        return [_udp(g, 1000.0, adv.CommandFlood(), n(int(1000 * flood_s)), 3, "flood:gcs")]
    if case == "sensor":
        fc_frames = adv.frames_from_tlog(
            f.out / "sitl" / "flight.tlog", source=adv.FC_ID, msg_id=dsam.MAVLINK_MSG_ID_DSAM_SENSOR
        )
        gen = adv.Cycle([adv.Mutations(fc_frames[:2000], kinds=("replay", "seq_jump")), adv.SensorTimes()])
        return [_udp(c, 200.0, gen, n(10**4), 4, "sensor:fc")]
    if case == "mocap":
        z = adv.ZenohAttacker(f.zenoh_endpoints, f.mocap_key, 200.0, adv.MocapGarbage(), seed=5,
                              max_count=n(10**4), max_s=n(10**4) / 200.0 * 3 + 60, name="mocap:zenoh")  # fmt: skip
        z.connected(5.0)
        return [z]
    if case == "realtime":
        return [
            _udp(g, 2000.0, adv.RandomDatagrams(), 10**7, 6, "junk:gcs"),
            _udp(c, 500.0, adv.RandomDatagrams(), 10**7, 7, "junk:fc"),
        ]
    raise ValueError(f"unknown case {case!r}; known: {', '.join(CASES)}")


def run_case(case: str, out: Path, scale: float, flood_s: float, rt_priority: int) -> dict:
    clock = "realtime" if case == "realtime" else "lockstep"
    f = AttackedFlight(out / case, "sitl_eight_short", clock, rt_priority=rt_priority, max_duration_s=900.0)
    attackers: list = []
    bounded = case != "realtime"

    def on_ready() -> None:
        attackers.extend(attackers_for(case, f, scale, flood_s))
        for a in attackers:
            a.start()

    def on_hover() -> None:  # hover until every bounded attacker has sent its count
        if not bounded:
            return
        for a in attackers:
            while a.is_alive() and f.alive():
                f.op.poll()
                a.join(0.05)

    t0 = time.monotonic()
    try:
        r = f.fly(on_ready=on_ready, on_hover=on_hover)
    finally:
        for a in attackers:
            a.close()
        r = f.close()
    lat = tick_latency(out / case)
    # a process that exited non-zero, or ended while the flight still needed it
    crashes = sum(1 for rc in (r.companion_rc, r.sitl_rc) if rc not in (0, None))
    if r.error and "exited" in r.error:
        crashes = max(crashes, 1)
    return {
        "case": case,
        "clock": clock,
        "sent": sum(a.sent for a in attackers),
        "crashes": crashes,
        "state_changes": state_changes_caused(r.states),
        "completed": bool(r.completed and r.companion_rc == 0 and r.sitl_rc == 0),
        "heartbeats_ok": r.heartbeats_in_flight() >= math.floor(r.flight_s / 1.5),
        "last_heartbeat": r.states[-1].value if r.states and r.states[-1] else None,
        "attacker_got_frames": sum(getattr(a, "received_frames", 0) for a in attackers),
        "states": [s.value if s else None for s in r.states],
        "error": r.error,
        "companion_rc": r.companion_rc,
        "sitl_rc": r.sitl_rc,
        "wall_s": round(time.monotonic() - t0, 1),
        **{f"tick_{k}": v for k, v in lat.items()},
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cases", default=",".join(CASES), help="comma-separated, of: " + ", ".join(CASES))
    ap.add_argument(
        "--scale", type=float, default=1.0, help="multiply every count (default 1: the full counts)"
    )
    ap.add_argument("--flood-s", type=float, default=30.0, help="seconds of the 1000/s command flood")
    ap.add_argument("--out", default=None, help="run directory (default: a temporary one)")
    ap.add_argument("--rt-priority", type=int, default=0, help="SCHED_FIFO of both processes (0: off)")
    ap.add_argument("--json", default=None, help="also write the rows to this file")
    args = ap.parse_args(argv)
    cases = [c.strip() for c in args.cases.split(",") if c.strip()]
    bad = [c for c in cases if c not in CASES]
    if bad or not args.scale > 0:
        ap.error(f"unknown case(s) {bad}" if bad else "--scale must be > 0")
    out = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="fuzz_ports_"))
    rows = []
    for case in cases:
        print(f"fuzz_ports: {case} ...", flush=True)
        row = run_case(case, out, args.scale, args.flood_s, args.rt_priority)
        rows.append(row)
        print(f"  {json.dumps(row)}", flush=True)
    head = f"{'case':<10} {'clock':<8} {'sent':>8} {'crashes':>7} {'state chg':>9} {'completed':>9} " \
           f"{'last hb':>9} {'tick med ms':>11} {'p99 ms':>7} {'miss>2ms':>8}"  # fmt: skip
    print(f"\nlogs in {out}\n{head}\n{'-' * len(head)}")
    ok = True
    for r in rows:
        print(
            f"{r['case']:<10} {r['clock']:<8} {r['sent']:>8} {r['crashes']:>7} {r['state_changes']:>9} "
            f"{'yes' if r['completed'] else 'NO':>9} {str(r['last_heartbeat']):>9} "
            f"{r.get('tick_median_ms', math.nan):>11.3f} "
            f"{r.get('tick_p99_ms', math.nan):>7.3f} {r.get('tick_miss_fraction', math.nan):>8.2%}"
        )
        ok &= r["crashes"] == 0 and r["state_changes"] == 0 and r["completed"]
    for r in rows:
        if r["error"] or r["state_changes"]:
            print(f"{r['case']}: {r['error'] or ''} states {r['states']}")
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=2) + "\n")
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
