"""systemd's notify protocol (sd_notify), without extra dependencies.

A service of ``Type=notify`` tells systemd it is ready (``READY=1``), feeds the watchdog
(``WATCHDOG=1``) at least every ``WatchdogSec`` and reports a status line (``STATUS=...``).
systemd passes the socket in ``$NOTIFY_SOCKET`` (a path, or an abstract socket when it starts
with ``@``) and the watchdog period in ``$WATCHDOG_USEC`` (for ``$WATCHDOG_PID`` == our pid).
Outside systemd the notifier is inert. Sending never raises: a failing notify socket must not
take the control loop down (failures are counted).
"""

from __future__ import annotations

import os
import socket
import time


class Notifier:
    def __init__(self, environ: dict[str, str] | None = None):
        env = os.environ if environ is None else environ
        self.address = env.get("NOTIFY_SOCKET") or None
        self.failures = 0
        self.sent = 0
        usec = env.get("WATCHDOG_USEC")
        pid = env.get("WATCHDOG_PID")
        self.watchdog_period_s: float | None = None
        if usec and (pid is None or pid == str(os.getpid())):
            try:
                self.watchdog_period_s = int(usec) / 1e6
            except ValueError:
                self.watchdog_period_s = None
        self._sock: socket.socket | None = None
        self._last_watchdog = -float("inf")
        if self.address:
            addr = self.address
            if addr.startswith("@"):
                addr = "\0" + addr[1:]
            self._addr = addr
            try:
                self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
            except OSError:
                self._sock = None
                self.failures += 1

    @property
    def enabled(self) -> bool:
        return self._sock is not None

    def notify(self, *fields: str) -> bool:
        if self._sock is None:
            return False
        try:
            self._sock.sendto("\n".join(fields).encode(), self._addr)
            self.sent += 1
            return True
        except OSError:
            self.failures += 1
            return False

    def ready(self, status: str = "") -> bool:
        return self.notify("READY=1", *([f"STATUS={status}"] if status else []))

    def status(self, text: str) -> bool:
        return self.notify(f"STATUS={text}")

    def stopping(self) -> bool:
        return self.notify("STOPPING=1")

    def watchdog(self, now_s: float | None = None) -> bool:
        """Feed the watchdog at most twice per period (call it from the control loop)."""
        if self.watchdog_period_s is None:
            return False
        now = time.monotonic() if now_s is None else now_s
        if now - self._last_watchdog < 0.5 * self.watchdog_period_s:
            return False
        self._last_watchdog = now
        return self.notify("WATCHDOG=1")

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None
