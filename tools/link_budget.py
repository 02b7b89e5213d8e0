"""Frame sizes and UART load of the companion <-> flight controller MAVLink 2 link.

Frame = 10-byte MAVLink 2 header + payload + 2-byte CRC (+ 13-byte signature when signing).
MAVLink 2 strips trailing zero bytes of the payload, so a frame is never longer than the
"full" size used for the budget (worst case); the "typical" column packs a representative
message to show what truncation saves in flight (for DSAM_SENSOR it depends on the last
field, status_flags: 0 strips one byte). Load at 8N1: 10 bits on the wire per byte.

    python tools/link_budget.py [--baud 921600] [--sensor-hz 500] [--command-hz 500] [--max-load 0.5]

Exits non-zero if a direction exceeds ``--max-load`` of the UART.
"""

from __future__ import annotations

import argparse
import sys

from dsam_companion.config.link import load_link
from dsam_companion.io.dialect.generated import dsam
from dsam_companion.io.mavlink import (
    MavlinkCodec,
    controller_status_msg,
    joint_position_cmd,
    rotor_speed_cmd,
    sensor_msg,
)

HEADER = 10
CRC = 2
SIGNATURE = 13
BITS_PER_BYTE_8N1 = 10


def _typical(msg: dsam.MAVLink_message) -> int:
    return len(MavlinkCodec(1, 1).encode(msg))  # unsigned frame, trailing zeros stripped


def _examples() -> dict[str, dsam.MAVLink_message]:
    return {
        "DSAM_SENSOR": sensor_msg(
            123456, [0.01, -0.02, 0.1], [0.1, -0.2, 9.81], [1100.0, 1105.0, 1098.0, 1101.0], [0.3, -0.1], 1
        ),
        "DSAM_ROTOR_SPEED_CMD": rotor_speed_cmd(1, 1, 123456, [1100.0, 1105.0, 1098.0, 1101.0]),
        "DSAM_JOINT_POSITION_CMD": joint_position_cmd(1, 1, 123456, [0.3, -0.1]),
        "DSAM_CONTROLLER_STATUS": controller_status_msg(123456, 6, 0, 0.004, 0.6, 3.1, 0),
        "HEARTBEAT": dsam.MAVLink_heartbeat_message(18, 8, 0, 6, 4, 3),
        "TIMESYNC": dsam.MAVLink_timesync_message(1_234_567_890_123, 9_876_543_210_987),
        "STATUSTEXT": dsam.MAVLink_statustext_message(6, b"x" * 50, 0, 0),
        "COMMAND_LONG": dsam.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0),
        "COMMAND_ACK": dsam.MAVLink_command_ack_message(400, 0, 0, 0, 1, 191),
    }


def _payload_size(name: str) -> int:
    return dsam.mavlink_map[getattr(dsam, f"MAVLINK_MSG_ID_{name}")].unpacker.size


def main(argv: list[str] | None = None) -> int:
    link = load_link("companion_serial")
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--baud", type=int, default=link.transport.serial_baud)
    ap.add_argument("--sensor-hz", type=float, default=500.0, help="DSAM_SENSOR rate (FC -> companion)")
    ap.add_argument(
        "--command-hz", type=float, default=500.0, help="rotor + joint command rate (companion -> FC)"
    )
    ap.add_argument("--status-hz", type=float, default=10.0, help="DSAM_CONTROLLER_STATUS rate")
    ap.add_argument("--statustext-hz", type=float, default=2.0, help="STATUSTEXT allowance per direction")
    ap.add_argument("--command-long-hz", type=float, default=1.0, help="COMMAND_LONG / COMMAND_ACK allowance")
    ap.add_argument("--max-load", type=float, default=0.5, help="allowed fraction of the UART per direction")
    a = ap.parse_args(argv)
    hb = link.timing.heartbeat_rate_hz
    ts = link.timing.timesync_rate_hz  # each side asks at this rate and answers the other's requests

    directions = {
        "FC -> companion": [
            ("DSAM_SENSOR", a.sensor_hz),
            ("HEARTBEAT", hb),
            ("TIMESYNC", 2 * ts),
            ("STATUSTEXT", a.statustext_hz),
            ("COMMAND_ACK", a.command_long_hz),
        ],
        "companion -> FC": [
            ("DSAM_ROTOR_SPEED_CMD", a.command_hz),
            ("DSAM_JOINT_POSITION_CMD", a.command_hz),
            ("DSAM_CONTROLLER_STATUS", a.status_hz),
            ("HEARTBEAT", hb),
            ("TIMESYNC", 2 * ts),
            ("STATUSTEXT", a.statustext_hz),
            ("COMMAND_LONG", a.command_long_hz),
        ],
    }
    ex = _examples()
    capacity_bytes_s = a.baud / BITS_PER_BYTE_8N1
    print(f"MAVLink 2 link budget at {a.baud} baud 8N1 ({capacity_bytes_s:.0f} bytes/s per direction)")
    print("frame = header 10 + payload + CRC 2 (+ signature 13); payload 'full' = before MAVLink 2")
    print("trailing-zero truncation (the budget uses it: worst case), 'typ' = a representative frame,")
    print("'ms sig' = time on the wire of one signed frame\n")
    hdr = f"{'message':<26}{'id':>6}{'payload':>8}{'frame':>7}{'signed':>7}{'typ':>5}{'rate Hz':>9}"
    hdr += f"{'B/s':>8}{'B/s sig':>9}{'ms sig':>8}"
    ok = True
    summary = []
    for direction, rows in directions.items():
        print(f"{direction}\n{hdr}")
        tot_u = tot_s = 0.0
        for name, hz in rows:
            p = _payload_size(name)
            fu, fs = HEADER + p + CRC, HEADER + p + CRC + SIGNATURE
            tot_u += fu * hz
            tot_s += fs * hz
            mid = getattr(dsam, f"MAVLINK_MSG_ID_{name}")
            wire_ms = fs * BITS_PER_BYTE_8N1 / a.baud * 1e3
            print(
                f"{name:<26}{mid:>6}{p:>8}{fu:>7}{fs:>7}{_typical(ex[name]):>5}{hz:>9g}"
                f"{fu * hz:>8.0f}{fs * hz:>9.0f}{wire_ms:>8.3f}"
            )
        lu, ls = tot_u / capacity_bytes_s, tot_s / capacity_bytes_s
        print(f"{'total':<26}{'':>6}{'':>8}{'':>7}{'':>7}{'':>5}{'':>9}{tot_u:>8.0f}{tot_s:>9.0f}")
        print(
            f"UART load: {100 * lu:.1f} % unsigned, {100 * ls:.1f} % signed (limit {100 * a.max_load:.0f} %)\n"
        )
        summary.append((direction, lu, ls))
        ok &= ls <= a.max_load and lu <= a.max_load
    for direction, lu, ls in summary:
        print(f"{direction}: {100 * lu:.1f} % unsigned, {100 * ls:.1f} % signed of {a.baud} baud")
    print("OK: both directions under the limit" if ok else "FAIL: a direction exceeds the limit")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
