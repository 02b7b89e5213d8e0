"""The lockstep protocol between ``dsam-sitl --clock lockstep`` and the companion.

In lockstep the simulation advances only when the companion has answered; the run is then
deterministic (same seed and parameters -> bit-identical ground truth) and as fast as the two
processes can go. Two standard MAVLink ``NAMED_VALUE_INT`` messages (common.xml, id 252) carry
the protocol, so the DSAM dialect is unchanged and ground stations simply show them as named
values:

==========  =================  ===========================================================
name        direction          value
==========  =================  ===========================================================
LS_MOCAP    SITL -> companion  frame number of the newest mocap pose the SITL has published
                               on Zenoh (``vicon/<subject>/pose``) before the next DSAM_SENSOR
LS_ACK      companion -> SITL  ``sample_time_us`` of the DSAM_SENSOR frame the companion has
                               finished with (uint32 carried in the int32 field: two's
                               complement, see :func:`to_int32`)
==========  =================  ===========================================================

``time_boot_ms`` of both is informational (the sender's view of the FC clock, ms).

What the SITL does (``sitl/server.py``)
---------------------------------------
1. *Handshake* (wall clock, bounded by ``--connect-timeout``): simulation time stays at 0 until
   a HEARTBEAT from the companion (the link's peer) with ``system_status`` other than
   MAV_STATE_UNINIT/MAV_STATE_BOOT has arrived and the mocap publisher has a matching Zenoh
   subscriber. (A companion that needs time to start should open its link only when it is
   ready to tick, or send MAV_STATE_BOOT in its heartbeat until then.)
2. For every sensor frame k, in this order on the wire: STATUSTEXTs of the FC's events; if
   mocap poses arrived (in simulated time) since frame k-1, each was put on Zenoh and then one
   ``LS_MOCAP = N`` (N = newest frame number put) goes out; then DSAM_SENSOR k.
3. The SITL then processes every message from the companion in arrival order (rotor and joint
   commands, COMMAND_LONG arm/disarm, ...) until ``LS_ACK`` with frame k's sample time
   arrives; then it steps the plant one frame period (2 ms at 500 Hz) and goes to 2.
   Nothing is applied "late": a command sent before the LS_ACK of frame k acts from t_k on.
   A bounded wall-clock wait (``--lockstep-timeout``, default 30 s) ends the run with a clear
   message when the companion stops answering. Only an LS_ACK from the link's peer (its system
   and component; signed when signing is on) naming frame k's sample time counts; others are
   counted and ignored. Without that ACK within ``--lockstep-resend`` (0.25 s) the SITL sends
   frame k again (same ``sample_time_us``, a new MAVLink sequence number), so one frame lost or
   dropped by the companion's link (e.g. after a spoofed sequence jump) does not stop the run.
4. This holds in every FC state (disarmed, armed, failsafe): the companion acknowledges every
   frame. Commands and acknowledgement are independent, so a companion that sends no command
   (disarmed, or deliberately silent to test the FC's command-timeout failsafe) still sends
   LS_ACK and the simulated 50 ms timeout fires exactly as it would in flight.

What the companion does (the whole of it)
-----------------------------------------
For every DSAM_SENSOR frame, in lockstep mode:

a. Before processing the frame: if an ``LS_MOCAP = N`` arrived before it, block until the
   mocap subscriber has seen frame number >= N (a bounded wait, e.g. 1 s; on timeout carry on
   and count it — the run is then no longer guaranteed deterministic). Mocap frames lost by
   the SITL's mocap model (dropouts) are never published and never announced; occluded
   frames are published with the occluded flag and announced like the others, so wait on
   the receiver's *newest frame number seen*, not on the newest visible pose.
b. Run the tick on the frame as usual; send its commands (joint command, rotor command,
   COMMAND_LONG, STATUSTEXT...), each rotor/joint command echoing the frame's
   ``sample_time_us``.
c. Send ``LS_ACK = to_int32(frame.sample_time_us)`` (:func:`ack_message`). Always, also when
   no command was sent, and only after everything else of this tick.
d. A frame with the same ``sample_time_us`` as the last one ticked is a re-send: answer it with
   the same commands and LS_ACK, without ticking again. A frame whose time the companion refuses
   (see ``dsam_companion.runtime.fc_clock``) is acknowledged too, so the SITL never waits on it.

Time base for the companion in lockstep: take "now" from the frames (``sample_time_us``), not
from the wall clock; mocap capture times are on the same clock (simulated seconds since the
SITL started). Stamping a mocap pose's arrival with the time of the last frame processed
makes arrival stamps deterministic too. Heartbeats and TIMESYNC may keep running on the wall
clock: the SITL's simulation does not depend on them.

Operator commands sent by a third party (a ground station) arrive at wall-clock moments and
are applied at whichever tick they arrive, unless the operator uses the SITL's *operator
barrier* (``dsam-sitl --operator-barrier``, ``sitl.server.OperatorBarrier``; ``dsam-sim
loopback`` does): the operator releases the simulation to a simulated time (``run <t_us>`` on
the SITL's stdin), the SITL runs to it, acknowledged frame by frame as above, and stops
(``held <t_us>`` on its stdout); the operator reads the companion's state and sends its
commands while nothing ticks, waits for their COMMAND_ACK, and releases it further. Every
command then acts between the same two ticks in every run, and the whole run is deterministic.

Real-time mode uses none of this: no LS_MOCAP is sent and LS_ACK is ignored.

Both sides import this module (the wire format of the protocol has one home); the SITL's
``sitl/lockstep.py`` re-exports it.
"""

from __future__ import annotations

from .mavlink import UINT32_WRAP, MAVLink_message, dialect

NAME_ACK = "LS_ACK"
NAME_MOCAP = "LS_MOCAP"
_INT32_MAX = (1 << 31) - 1


def to_int32(value: int) -> int:
    """A uint32 (e.g. a ``sample_time_us``) as the int32 of the same bits."""
    v = int(value) % UINT32_WRAP
    return v - UINT32_WRAP if v > _INT32_MAX else v


def from_int32(value: int) -> int:
    """Inverse of :func:`to_int32`."""
    return int(value) % UINT32_WRAP


def ack_message(sample_time_us: int) -> MAVLink_message:
    """The companion's end-of-tick acknowledgement of the frame with ``sample_time_us``."""
    t = int(sample_time_us) % UINT32_WRAP
    return dialect.MAVLink_named_value_int_message(t // 1000, NAME_ACK.encode(), to_int32(t))


def mocap_announce_message(t_fc_us: int, frame_number: int) -> MAVLink_message:
    """The SITL's announcement that mocap frame ``frame_number`` has been put on Zenoh."""
    n = int(frame_number)
    if not 0 <= n <= _INT32_MAX:
        raise ValueError(f"mocap frame number {n} does not fit the int32 of NAMED_VALUE_INT")
    return dialect.MAVLink_named_value_int_message(
        (int(t_fc_us) // 1000) % UINT32_WRAP, NAME_MOCAP.encode(), n
    )


def _name(msg: MAVLink_message) -> str:
    name = msg.name
    if isinstance(name, bytes):
        name = name.decode("ascii", errors="replace")
    return name.rstrip("\x00")


def parse(msg: MAVLink_message) -> tuple[str, int] | None:
    """``("ack", sample_time_us)``, ``("mocap", frame_number)`` or None for any other message."""
    if msg.get_msgId() != dialect.MAVLINK_MSG_ID_NAMED_VALUE_INT:
        return None
    name = _name(msg)
    if name == NAME_ACK:
        return "ack", from_int32(msg.value)
    if name == NAME_MOCAP:
        return "mocap", int(msg.value)
    return None


__all__ = [
    "NAME_ACK",
    "NAME_MOCAP",
    "ack_message",
    "from_int32",
    "mocap_announce_message",
    "parse",
    "to_int32",
]
