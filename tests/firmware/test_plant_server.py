"""The plant's side of the FC <-> plant protocol (``sitl/plant_server.py``) over a real UDP socket:
a command steps one frame and is answered with its samples on the plant's clock, a repeated
seq is answered again without stepping, junk is counted and never answered, a seq gap counted."""

from __future__ import annotations

import socket
import warnings

import numpy as np

from dsam_companion.config.sitl import load_sitl
from dsam_companion.config.vehicle import load_vehicle
from sitl.plant import Plant
from sitl.plant_server import SAMPLE, PlantCommand, PlantServer, encode_command, open_socket


def test_commands_step_frames_repeats_do_not_and_junk_is_counted():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        vehicle = load_vehicle("sim_nominal")
    plant = Plant(vehicle, load_sitl("ground"))
    plant.reset(plant.ground_rest_pose(), omega_rotor0=np.zeros(4))
    sock = open_socket(0)
    server = PlantServer(plant, sock)
    fc = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    fc.bind(("127.0.0.1", 0))
    fc.settimeout(2.0)
    addr = fc.getsockname()
    try:

        def exchange(data: bytes) -> bytes:
            fc.sendto(data, sock.getsockname())
            got, src = sock.recvfrom(512)
            server.handle(got, src)
            return fc.recv(512)

        cmd = PlantCommand(0, (300.0, 300.0, 300.0, 300.0), (0.2, -0.1), True, True, False)
        r0 = exchange(encode_command(cmd))
        f = SAMPLE.unpack(r0)
        assert f[0] == b"DPS1" and f[1] == 0 and f[2] == 2000  # one 2 ms frame, on the plant's clock
        assert abs(f[8] - 9.81) < 0.5  # specific force z at rest (gyro f[3:6], accel f[6:9])
        assert f[-3] == 1  # rotor telemetry valid
        assert exchange(encode_command(cmd)) == r0 and server.frames == 1 and server.repeats == 1
        fc.sendto(b"DPC1" + bytes(10), sock.getsockname())
        server.handle(*sock.recvfrom(512))
        assert server.malformed == 1
        nan = encode_command(PlantCommand(1, (float("nan"), 0.0, 0.0, 0.0), (0.0, 0.0), False, True, False))
        fc.sendto(nan, sock.getsockname())
        server.handle(*sock.recvfrom(512))
        assert server.malformed == 2 and server.frames == 1
        fc.settimeout(0.2)
        try:
            fc.recv(512)
            raise AssertionError("junk was answered")
        except TimeoutError:
            pass
        fc.settimeout(2.0)
        r5 = SAMPLE.unpack(
            exchange(encode_command(PlantCommand(5, (0.0,) * 4, (0.0, 0.0), False, True, False)))
        )
        assert r5[1] == 5 and r5[2] == 4000 and server.seq_gaps == 1 and server.frames == 2
        assert addr == fc.getsockname()
    finally:
        fc.close()
        server.close()
