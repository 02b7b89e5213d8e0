"""sd_notify protocol against a real unix datagram socket."""

from __future__ import annotations

import os
import socket
import uuid

from dsam_companion.runtime.notify import Notifier


def test_inert_outside_systemd():
    n = Notifier({})
    assert not n.enabled and not n.ready() and not n.watchdog(0.0)


def test_ready_status_and_watchdog_reach_the_socket(tmp_path):
    path = str(tmp_path / "notify.sock")
    srv = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    srv.bind(path)
    srv.settimeout(2.0)
    try:
        n = Notifier({"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "200000", "WATCHDOG_PID": str(os.getpid())})
        assert n.watchdog_period_s == 0.2
        assert n.ready("hovering")
        assert srv.recv(4096) == b"READY=1\nSTATUS=hovering"
        assert n.watchdog(10.0)
        assert srv.recv(4096) == b"WATCHDOG=1"
        assert not n.watchdog(10.05)  # rate-limited to twice per period
        assert n.watchdog(10.11)
        assert srv.recv(4096) == b"WATCHDOG=1"
        assert n.stopping() and srv.recv(4096) == b"STOPPING=1"
    finally:
        srv.close()


def test_abstract_socket_and_other_pids_watchdog():
    name = f"dsam-test-{uuid.uuid4().hex}"
    srv = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    srv.bind("\0" + name)
    srv.settimeout(2.0)
    try:
        n = Notifier({"NOTIFY_SOCKET": "@" + name, "WATCHDOG_USEC": "100000", "WATCHDOG_PID": "1"})
        assert n.watchdog_period_s is None  # the watchdog belongs to another process
        assert n.status("x") and srv.recv(4096) == b"STATUS=x"
    finally:
        srv.close()


def test_a_dead_socket_never_raises(tmp_path):
    n = Notifier({"NOTIFY_SOCKET": str(tmp_path / "missing.sock")})
    assert not n.ready()
    assert n.failures == 1
