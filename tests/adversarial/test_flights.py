"""Lockstep loopback flights (SITL and companion as two processes, free ports, campaign
``sitl_eight_short``) flown by an outside ground station while the project's fuzzer
(``sitl/adversary.py``) attacks them over UDP and Zenoh. The issue's targets, asserted from
outside: both processes alive to the end, the flight completes (DISARMED after flying, the SITL
exits 0), no state change caused by the attacker (the heartbeats' states are exactly the nominal
sequence), no command of the attacker accepted, the real ground station keeps its heartbeats
(>= 1 per 1.5 s) and gets refusals at most about once a second, and no attacker receives a frame.

Two flights: one under junk and foreign traffic on both ports plus a 1000/s command flood, one
under replayed and hostile-time sensor frames from the peer's id plus mocap garbage.
"""

from __future__ import annotations

import math

from dsam_companion.io.dialect.generated import dsam
from experiments.attacked_flight import AttackedFlight, FlightResult, is_nominal_sequence
from sitl import adversary as adv

LOCAL = "127.0.0.1"
ATTACK_MAX_S = 240.0  # bounded: the flight's own waits end long before


def _check_flight(r: FlightResult, attackers, t_flood: tuple[float, float]) -> None:
    """Every target checked; one assertion listing all that failed."""
    failed = []
    if not (r.completed and r.alive_to_the_end):
        failed.append(f"flight not completed: {r.error}")
    if r.companion_rc != 0 or r.sitl_rc != 0:
        failed.append(f"exit codes: companion {r.companion_rc}, SITL {r.sitl_rc}")
    if not is_nominal_sequence(r.states):
        failed.append(f"states seen by the ground station: {[s.value if s else None for s in r.states]}")
    if len(r.accepted()) != 4:  # arm, takeoff, start, land: ours only
        failed.append(f"accepted commands: {r.accepted()}")
    n_hb = r.heartbeats_in_flight()
    if n_hb < math.floor(r.flight_s / 1.5):
        failed.append(f"{n_hb} heartbeats at the ground station in {r.flight_s:.1f} s of flight")
    flood_s = t_flood[1] - t_flood[0]
    refusals = r.refusals(*t_flood)
    if len(refusals) > math.ceil(flood_s) + 1:
        failed.append(f"{len(refusals)} refusal texts in {flood_s:.1f} s of attack, e.g. {refusals[:2]}")
    for a in attackers:
        if a.sent == 0:
            failed.append(f"{a.name} sent nothing")
        if a.received_frames:
            failed.append(f"{a.name} received {a.received_by_name}")
    assert not failed, (
        "\n".join(failed) + f"\n--- companion ---\n{r.companion_tail}\n--- sitl ---\n{r.sitl_tail}"
    )


def test_flight_under_junk_foreign_frames_and_a_command_flood(tmp_path):
    f = AttackedFlight(tmp_path, "sitl_eight_short", "lockstep")
    attackers: list[adv.UdpAttacker] = []
    t_flood = [math.nan, math.nan]

    def attack() -> None:
        for port, where in ((f.gcs_port, "gcs"), (f.fc_port, "fc")):
            attackers.append(
                adv.UdpAttacker((LOCAL, port), 200.0, adv.RandomDatagrams(), seed=port,
                                max_count=10**6, max_s=ATTACK_MAX_S, name=f"random-{where}")
            )  # fmt: skip
            attackers.append(
                adv.UdpAttacker((LOCAL, port), 200.0, adv.ValidFrames(), seed=port + 1,
                                max_count=10**6, max_s=ATTACK_MAX_S, name=f"valid-crc-{where}")
            )  # fmt: skip
        attackers.append(
            adv.UdpAttacker((LOCAL, f.gcs_port), 1000.0, adv.CommandFlood(source=(42, 190)), seed=0,
                            max_count=10**6, max_s=ATTACK_MAX_S, name="command-flood-gcs")
        )  # fmt: skip
        for a in attackers:
            a.start()
        t_flood[0] = f.result.t_ready_s

    try:
        r = f.fly(on_ready=attack)
        t_flood[1] = r.t_end_s
    finally:
        for a in attackers:
            a.close()
        r = f.close()
    _check_flight(r, attackers, (t_flood[0], t_flood[1]))


def test_flight_under_replayed_and_hostile_time_sensor_frames_and_mocap_garbage(tmp_path):
    f = AttackedFlight(tmp_path, "sitl_eight_short", "lockstep")
    attackers: list = []
    zen: list[adv.ZenohAttacker] = []

    def attack() -> None:
        # genuine DSAM_SENSOR frames the SITL sent so far, from its own tlog: replayed later
        captured = adv.frames_from_tlog(
            tmp_path / "sitl" / "flight.tlog", source=adv.FC_ID, msg_id=dsam.MAVLINK_MSG_ID_DSAM_SENSOR
        )
        assert captured, "no genuine sensor frame captured"
        gen = adv.Cycle([
            adv.Mutations(captured[:200], kinds=("replay", "seq_jump")),
            adv.SensorTimes(kinds=("zero",)),
            adv.SensorTimes(kinds=("past", "future")),
        ])  # fmt: skip
        attackers.append(
            adv.UdpAttacker((LOCAL, f.fc_port), 60.0, gen, seed=1, max_count=10**6, max_s=ATTACK_MAX_S,
                            name="sensor-replay-fc")
        )  # fmt: skip
        z = adv.ZenohAttacker(
            f.zenoh_endpoints, f.mocap_key, 100.0, adv.MocapGarbage(), seed=2, max_count=10**6,
            max_s=ATTACK_MAX_S, name="mocap-garbage",
        )  # fmt: skip
        zen.append(z)
        assert z.connected(5.0), "the mocap attacker reached no subscriber"
        attackers[0].start()
        z.start()

    try:
        r = f.fly(on_ready=attack)
    finally:
        for a in attackers + zen:
            a.close()
        r = f.close()
    _check_flight(r, attackers, (r.t_ready_s, r.t_end_s))
    assert zen and zen[0].sent > 0 and zen[0].genuine_seen > 0
