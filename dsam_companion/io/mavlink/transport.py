"""Byte transports of the link: :class:`UdpTransport` (datagrams with source address and kernel
receive time) and :class:`SerialTransport` (termios, raw 8N1, no dependency); both are
non-blocking."""

from __future__ import annotations

import os
import socket
import struct
import sys
import time
from typing import Any, Protocol

from ...config.link import LinkParams


class Transport(Protocol):
    def read(self) -> bytes: ...
    def write(self, data: bytes) -> bool: ...
    def fileno(self) -> int: ...
    def close(self) -> None: ...


def _split_host_port(value: str) -> tuple[str, int]:
    host, _, port = value.rpartition(":")
    return host, int(port)


# Linux's SO_TIMESTAMPNS (= SCM_TIMESTAMPNS; asm-generic and x86: 35), not exported by Python's
# socket module: the kernel stamps each datagram with CLOCK_REALTIME (struct timespec) on arrival.
_SO_TIMESTAMPNS = 35
_TIMESPEC = struct.Struct("@qq")


class UdpTransport:
    """Non-blocking UDP datagram transport. ``remote`` is where ``write`` sends (None: nothing is
    sent, counted in ``tx_no_peer``). :meth:`read_datagrams` returns each datagram with its
    source address and never changes ``remote``: :class:`MavlinkLink` decides who the reply peer
    is. The byte-stream :meth:`read` of a transport made with ``remote=None`` answers whoever
    sent the last datagram (for simple tools; a link never uses it on UDP).

    ``rx_time_monotonic_s``: when the first datagram of the last non-empty ``read`` arrived, on
    the monotonic clock -- the kernel's receive timestamp (SO_TIMESTAMPNS, CLOCK_REALTIME mapped
    to CLOCK_MONOTONIC at the read) where the platform has it, else the time of the read. Time
    spent waiting in the socket buffer while the process was busy is therefore counted."""

    def __init__(
        self, local: tuple[str, int], remote: tuple[str, int] | None = None, rcvbuf_bytes: int = 1 << 20
    ):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf_bytes)
        self.kernel_rx_timestamps = False
        if sys.platform.startswith("linux"):
            try:
                self.sock.setsockopt(socket.SOL_SOCKET, _SO_TIMESTAMPNS, 1)
                self.kernel_rx_timestamps = True
            except OSError:
                pass
        self._anc_size = socket.CMSG_SPACE(_TIMESPEC.size)
        self.rx_time_monotonic_s: float | None = None
        try:
            self.sock.bind(local)
        except OSError as exc:
            self.sock.close()
            raise OSError(exc.errno, f"cannot bind UDP {local[0]}:{local[1]}: {exc.strerror}") from None
        self.sock.setblocking(False)
        self.remote = remote
        self._learn = remote is None
        self.tx_errors = 0
        self.tx_no_peer = 0

    @property
    def local_address(self) -> tuple[str, int]:
        return self.sock.getsockname()

    def fileno(self) -> int:
        return self.sock.fileno()

    def read_datagrams(self, max_count: int | None = None) -> list[tuple[bytes, tuple[str, int], float]]:
        """Up to ``max_count`` (None: all) queued datagrams, oldest first, each as ``(data,
        source address, arrival time on the monotonic clock in s)``. The arrival time is the
        kernel's receive timestamp where the platform has it, else the time of this read;
        ``rx_time_monotonic_s`` becomes the first datagram's."""
        got: list[tuple[bytes, tuple[str, int], int]] = []
        recvmsg, anc_size = self.sock.recvmsg, self._anc_size
        while max_count is None or len(got) < max_count:
            try:
                data, anc, _flags, addr = recvmsg(65535, anc_size)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:  # e.g. ECONNREFUSED reported from an earlier send
                break
            stamp = -1
            for level, kind, payload in anc:
                if level == socket.SOL_SOCKET and kind == _SO_TIMESTAMPNS and len(payload) >= _TIMESPEC.size:
                    sec, nsec = _TIMESPEC.unpack_from(payload)
                    stamp = sec * 1_000_000_000 + nsec
            got.append((data, addr, stamp))
        if not got:
            return []
        mono_ns, real_ns = time.monotonic_ns(), time.time_ns()
        out = [
            (
                data,
                addr,
                (mono_ns - min(max(real_ns - stamp, 0), 10**9)) * 1e-9 if stamp > 0 else mono_ns * 1e-9,
            )
            for data, addr, stamp in got
        ]
        self.rx_time_monotonic_s = out[0][2]
        return out

    def read(self) -> bytes:
        chunks = []
        first_ns = None
        while True:
            try:
                data, anc, _flags, addr = self.sock.recvmsg(65535, self._anc_size)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:  # e.g. ECONNREFUSED reported from an earlier send
                break
            chunks.append(data)
            if first_ns is None:
                for level, kind, payload in anc:
                    if (
                        level == socket.SOL_SOCKET
                        and kind == _SO_TIMESTAMPNS
                        and len(payload) >= _TIMESPEC.size
                    ):
                        sec, nsec = _TIMESPEC.unpack_from(payload)
                        first_ns = sec * 1_000_000_000 + nsec
                if first_ns is None:
                    first_ns = -1  # no stamp: the time of the read below
            if self._learn:
                self.remote = addr
        if chunks:
            mono_ns, real_ns = time.monotonic_ns(), time.time_ns()
            if first_ns is not None and first_ns > 0:
                self.rx_time_monotonic_s = (mono_ns - min(max(real_ns - first_ns, 0), 10**9)) * 1e-9
            else:
                self.rx_time_monotonic_s = mono_ns * 1e-9
        return b"".join(chunks)

    def write(self, data: bytes) -> bool:
        if self.remote is None:
            self.tx_no_peer += 1
            return False
        try:
            self.sock.sendto(data, self.remote)
            return True
        except OSError:
            self.tx_errors += 1
            return False

    def close(self) -> None:
        self.sock.close()


class SerialTransport:
    """Raw 8N1 UART through termios (no pyserial), non-blocking. Writes that the kernel cannot
    take at once are queued (up to ``max_queue_bytes``; whole frames beyond that are dropped and
    counted in ``tx_dropped``) and retried on every read/write. ``rx_time_monotonic_s``: the
    time of the last non-empty read (a UART has no per-byte kernel timestamp)."""

    def __init__(self, device: str, baud: int, rtscts: bool = False, max_queue_bytes: int = 16384):
        import termios

        speed = getattr(termios, f"B{baud}", None)
        if speed is None:
            raise ValueError(f"{device}: baud rate {baud} is not supported by this system's termios")
        try:
            self.fd = os.open(device, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        except OSError as exc:
            raise OSError(exc.errno, f"cannot open serial device {device}: {exc.strerror}") from None
        try:
            attrs = termios.tcgetattr(self.fd)
            iflag, oflag, cflag, lflag = attrs[0], attrs[1], attrs[2], attrs[3]
            iflag &= ~(
                termios.IGNBRK | termios.BRKINT | termios.PARMRK | termios.ISTRIP | termios.INLCR
                | termios.IGNCR | termios.ICRNL | termios.IXON | termios.IXOFF | termios.IXANY | termios.INPCK
            )  # fmt: skip
            oflag &= ~termios.OPOST
            lflag &= ~(termios.ECHO | termios.ECHONL | termios.ICANON | termios.ISIG | termios.IEXTEN)
            cflag &= ~(termios.CSIZE | termios.PARENB | termios.CSTOPB | termios.CRTSCTS)
            cflag |= termios.CS8 | termios.CREAD | termios.CLOCAL
            if rtscts:
                cflag |= termios.CRTSCTS
            attrs[0], attrs[1], attrs[2], attrs[3] = iflag, oflag, cflag, lflag
            attrs[4] = attrs[5] = speed
            attrs[6][termios.VMIN] = 0
            attrs[6][termios.VTIME] = 0
            termios.tcsetattr(self.fd, termios.TCSANOW, attrs)
            termios.tcflush(self.fd, termios.TCIOFLUSH)
        except Exception:
            os.close(self.fd)
            raise
        self.device = device
        self.baud = baud
        self._queue = bytearray()
        self.max_queue_bytes = max_queue_bytes
        self.tx_errors = 0
        self.tx_dropped = 0
        self.rx_errors = 0
        self.rx_time_monotonic_s: float | None = None

    def fileno(self) -> int:
        return self.fd

    def _drain(self) -> None:
        while self._queue:
            try:
                n = os.write(self.fd, self._queue)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                self.tx_errors += 1
                self._queue.clear()
                return
            if n <= 0:
                return
            del self._queue[:n]

    def read(self) -> bytes:
        self._drain()
        chunks = []
        while True:
            try:
                data = os.read(self.fd, 4096)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:  # device gone (EIO/ENXIO): counted; link-loss detection reports it
                self.rx_errors += 1
                break
            if not data:
                break
            chunks.append(data)
        if chunks:
            self.rx_time_monotonic_s = time.monotonic()
        return b"".join(chunks)

    def write(self, data: bytes) -> bool:
        if len(self._queue) + len(data) > self.max_queue_bytes:
            self._drain()
            if len(self._queue) + len(data) > self.max_queue_bytes:
                self.tx_dropped += 1
                return False
        self._queue += data
        self._drain()
        return True

    def close(self) -> None:
        with _suppress_oserror():
            os.close(self.fd)


class _suppress_oserror:
    def __enter__(self) -> None:
        return None

    def __exit__(self, et: Any, ev: Any, tb: Any) -> bool:
        return et is not None and issubclass(et, OSError)


def open_transport(params: LinkParams) -> UdpTransport | SerialTransport:
    t = params.transport
    if t.kind == "udp":
        remote = _split_host_port(t.udp_remote) if t.udp_remote else None
        return UdpTransport(_split_host_port(t.udp_local), remote)
    return SerialTransport(t.serial_device, t.serial_baud, t.serial_rtscts)
