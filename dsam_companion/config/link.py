"""MAVLink link parameter set: who we are, who the peer is, the transport (UDP or serial UART),
heartbeat / link-loss / TIMESYNC timing, MAVLink 2 signing and parser policy.

Files live in ``params/link/``; ``base.toml`` holds the shared timing and policy, the leaf files
(``companion_udp``, ``sitl_udp``, ``companion_serial``, ``fc_serial``) extend it with identity
and transport.

Signing: ``signing.key_file`` names a file holding the 32-byte secret key, either as 32 raw
bytes or as 64 hexadecimal characters (an optional trailing newline is allowed). An empty
string disables signing. A relative path is taken relative to the parameter file that set it;
``~`` is expanded. The file must not be accessible by group or others (``chmod 600``):
:func:`load_signing_key` refuses it otherwise, naming the file and the rule.

``signing.timestamp_file`` is where the link keeps its signing timestamps across restarts (our
outgoing one and the last one of every incoming stream), so that no frame signed before a
restart is accepted after it; ``''`` = the key file's path + ``.timestamps``. Relative paths
resolve like ``key_file``. Two links that share a key file must set different timestamp files.

Sources: ``peer.allowed_system_ids`` lists the system ids whose frames the link returns (empty =
only ``peer.system_id``); frames from any other system, and frames claiming our own
system+component id, are counted and dropped.
"""

from __future__ import annotations

import os
import stat
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

import numpy as np

from .core import ParameterError, ParamsBase, load_params, param_error, section, spec
from .search import resolve_param_file

SERIAL_BAUDS = (57600, 115200, 230400, 460800, 500000, 921600, 1000000, 1500000, 2000000)
SIGNING_KEY_LEN = 32

# The HEARTBEAT enum names identity.mav_type / identity.autopilot may name: every MAV_TYPE_* and
# MAV_AUTOPILOT_* constant of the DSAM dialect (io/dialect; tests/io/test_io_layout.py checks
# that these lists match it). Written out here so that config does not import the io layer.
MAV_TYPE_NAMES = frozenset(
    {
        "MAV_TYPE_ADSB",
        "MAV_TYPE_AIRSHIP",
        "MAV_TYPE_ANTENNA_TRACKER",
        "MAV_TYPE_BATTERY",
        "MAV_TYPE_CAMERA",
        "MAV_TYPE_CHARGING_STATION",
        "MAV_TYPE_COAXIAL",
        "MAV_TYPE_DECAROTOR",
        "MAV_TYPE_DODECAROTOR",
        "MAV_TYPE_ENUM_END",
        "MAV_TYPE_FIXED_WING",
        "MAV_TYPE_FLAPPING_WING",
        "MAV_TYPE_FLARM",
        "MAV_TYPE_FREE_BALLOON",
        "MAV_TYPE_GCS",
        "MAV_TYPE_GENERIC",
        "MAV_TYPE_GENERIC_MULTIROTOR",
        "MAV_TYPE_GIMBAL",
        "MAV_TYPE_GPS",
        "MAV_TYPE_GRIPPER",
        "MAV_TYPE_GROUND_QUADRUPED",
        "MAV_TYPE_GROUND_ROVER",
        "MAV_TYPE_HELICOPTER",
        "MAV_TYPE_HEXAROTOR",
        "MAV_TYPE_ILLUMINATOR",
        "MAV_TYPE_IMU",
        "MAV_TYPE_KITE",
        "MAV_TYPE_LOG",
        "MAV_TYPE_OCTOROTOR",
        "MAV_TYPE_ODID",
        "MAV_TYPE_ONBOARD_CONTROLLER",
        "MAV_TYPE_OSD",
        "MAV_TYPE_PARACHUTE",
        "MAV_TYPE_PARAFOIL",
        "MAV_TYPE_QUADROTOR",
        "MAV_TYPE_ROCKET",
        "MAV_TYPE_SERVO",
        "MAV_TYPE_SPACECRAFT_ORBITER",
        "MAV_TYPE_SUBMARINE",
        "MAV_TYPE_SURFACE_BOAT",
        "MAV_TYPE_TRICOPTER",
        "MAV_TYPE_VTOL_DUOROTOR",
        "MAV_TYPE_VTOL_GYRODYNE",
        "MAV_TYPE_VTOL_QUADROTOR",
        "MAV_TYPE_VTOL_RESERVED2",
        "MAV_TYPE_VTOL_RESERVED3",
        "MAV_TYPE_VTOL_RESERVED4",
        "MAV_TYPE_VTOL_RESERVED5",
        "MAV_TYPE_VTOL_TILTROTOR",
        "MAV_TYPE_WINCH",
    }
)
MAV_AUTOPILOT_NAMES = frozenset(
    {
        "MAV_AUTOPILOT_AEROB",
        "MAV_AUTOPILOT_AIRRAILS",
        "MAV_AUTOPILOT_ARDUPILOTMEGA",
        "MAV_AUTOPILOT_ARMAZILA",
        "MAV_AUTOPILOT_ASLUAV",
        "MAV_AUTOPILOT_AUTOQUAD",
        "MAV_AUTOPILOT_ENUM_END",
        "MAV_AUTOPILOT_FP",
        "MAV_AUTOPILOT_GENERIC",
        "MAV_AUTOPILOT_GENERIC_MISSION_FULL",
        "MAV_AUTOPILOT_GENERIC_WAYPOINTS_AND_SIMPLE_NAVIGATION_ONLY",
        "MAV_AUTOPILOT_GENERIC_WAYPOINTS_ONLY",
        "MAV_AUTOPILOT_INVALID",
        "MAV_AUTOPILOT_OPENPILOT",
        "MAV_AUTOPILOT_PPZ",
        "MAV_AUTOPILOT_PX4",
        "MAV_AUTOPILOT_REFLEX",
        "MAV_AUTOPILOT_RESERVED",
        "MAV_AUTOPILOT_SLUGS",
        "MAV_AUTOPILOT_SMACCMPILOT",
        "MAV_AUTOPILOT_SMARTAP",
        "MAV_AUTOPILOT_UDB",
    }
)


def _check_host_port(key: str, value: str, allow_empty: bool) -> None:
    if value == "" and allow_empty:
        return
    host, sep, port = value.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 <= int(port) <= 65535:
        raise param_error(key, f"must be 'host:port' with a port in 0..65535, got {value!r}")


@dataclass(frozen=True)
class IdentityParams(ParamsBase):
    _section: ClassVar[str] = "identity"
    system_id: int = spec("int", ge=1, le=255, doc="our MAVLink system id")
    component_id: int = spec(
        "int", ge=1, le=255, doc="our MAVLink component id (191 = onboard computer, 1 = autopilot)"
    )
    mav_type: str = spec("str", doc="HEARTBEAT type, a MAV_TYPE enum name, e.g. MAV_TYPE_ONBOARD_CONTROLLER")
    autopilot: str = spec("str", doc="HEARTBEAT autopilot, a MAV_AUTOPILOT enum name")

    def check(self) -> None:
        for name, prefix, known in (
            ("mav_type", "MAV_TYPE_", MAV_TYPE_NAMES),
            ("autopilot", "MAV_AUTOPILOT_", MAV_AUTOPILOT_NAMES),
        ):
            v = getattr(self, name)
            if v not in known:
                raise param_error(
                    self.key(name), f"must be a {prefix[:-1]} enum name (e.g. {prefix}GENERIC), got {v!r}"
                )


@dataclass(frozen=True)
class PeerParams(ParamsBase):
    _section: ClassVar[str] = "peer"
    system_id: int = spec(
        "int", ge=1, le=255, doc="the peer's system id (frames from it keep the link alive)"
    )
    component_id: int = spec(
        "int", ge=0, le=255, doc="the peer's component id; 0 = any component of that system"
    )
    allowed_system_ids: tuple[int, ...] = spec(
        "array",
        ge=1,
        le=255,
        doc="system ids whose frames the link returns (e.g. several ground stations); [] = only system_id",
    )

    def check(self) -> None:
        key = self.key("allowed_system_ids")
        arr = np.asarray(self.allowed_system_ids, dtype=float)
        if arr.ndim != 1:
            raise param_error(key, "must be a flat list of system ids")
        if not np.all(arr == np.round(arr)):
            raise param_error(
                key, f"every element must be an integer system id in 1..255 (got {arr.tolist()})"
            )
        ids = tuple(int(v) for v in arr)
        if len(set(ids)) != len(ids):
            raise param_error(key, f"system ids must be unique (got {list(ids)})")
        object.__setattr__(self, "allowed_system_ids", ids)

    @property
    def allowed_sources(self) -> frozenset[int]:
        """The system ids the link accepts frames from."""
        return frozenset(self.allowed_system_ids or (self.system_id,))


@dataclass(frozen=True)
class TransportParams(ParamsBase):
    _section: ClassVar[str] = "transport"
    kind: str = spec(
        "str", choices=("udp", "serial"), doc="which transport is used; the other's keys are ignored"
    )
    udp_local: str = spec("str", doc="UDP bind address 'host:port' (port 0 = any free port)")
    udp_remote: str = spec(
        "str",
        doc="UDP peer 'host:port' (datagrams from any other address are dropped unparsed); '' = reply to "
        "the address the allowed peer speaks from (learnt from accepted frames, sticky while it is alive)",
    )
    serial_device: str = spec("str", doc="serial device path, e.g. /dev/ttyAMA0")
    serial_baud: int = spec("int", choices=SERIAL_BAUDS, unit="baud", doc="UART rate, 8N1")
    serial_rtscts: bool = spec("bool", doc="hardware flow control (RTS/CTS)")

    def check(self) -> None:
        _check_host_port(self.key("udp_local"), self.udp_local, allow_empty=False)
        _check_host_port(self.key("udp_remote"), self.udp_remote, allow_empty=True)
        if self.kind == "serial" and not self.serial_device:
            raise param_error(self.key("serial_device"), "must name a device when kind = 'serial'")


@dataclass(frozen=True)
class TimingParams(ParamsBase):
    _section: ClassVar[str] = "timing"
    heartbeat_rate_hz: float = spec("float", gt=0.0, le=50.0, unit="Hz", doc="our HEARTBEAT rate")
    timesync_rate_hz: float = spec(
        "float", ge=0.0, le=100.0, unit="Hz", doc="TIMESYNC request rate; 0 = never ask"
    )
    frame_timeout_s: float = spec(
        "float", gt=0.0, unit="s", doc="link lost when no frame from the peer for this long"
    )
    heartbeat_timeout_s: float = spec(
        "float", gt=0.0, unit="s", doc="link lost when no HEARTBEAT from the peer for this long"
    )


@dataclass(frozen=True)
class TimesyncParams(ParamsBase):
    _section: ClassVar[str] = "timesync"
    window: int = spec("int", ge=1, le=1024, doc="samples kept (newest)")
    best_of: int = spec(
        "int", ge=1, le=1024, doc="the offset is the median over the best_of lowest-RTT samples in the window"
    )
    max_rtt_s: float = spec("float", gt=0.0, unit="s", doc="samples with a longer round trip are discarded")
    min_samples: int = spec(
        "int", ge=1, le=1024, doc="samples needed before the estimate counts as converged"
    )

    def check(self) -> None:
        if self.best_of > self.window:
            raise param_error(self.key("best_of"), f"must be <= window ({self.window})")
        if self.min_samples > self.window:
            raise param_error(self.key("min_samples"), f"must be <= window ({self.window})")


@dataclass(frozen=True)
class SigningParams(ParamsBase):
    _section: ClassVar[str] = "signing"
    key_file: str = spec(
        "str", doc="file with the 32-byte secret key (raw or 64 hex chars); '' = signing off"
    )
    link_id: int = spec("int", ge=0, le=255, doc="MAVLink 2 signing link id of our outgoing stream")
    accept_unsigned: tuple[str, ...] = spec(
        "str_list",
        doc="message names accepted unsigned when signing is on (only HEARTBEAT, RADIO_STATUS allowed)",
    )
    timestamp_file: str = spec(
        "str", doc="where the signing timestamps persist across restarts; '' = key_file + '.timestamps'"
    )
    persist_period_s: float = spec(
        "float",
        gt=0.0,
        unit="s",
        doc="how often the timestamps are written (also at close and after a command)",
    )

    ALLOWED_UNSIGNED: ClassVar[tuple[str, ...]] = ("HEARTBEAT", "RADIO_STATUS")

    def check(self) -> None:
        bad = [n for n in self.accept_unsigned if n not in self.ALLOWED_UNSIGNED]
        if bad:
            raise param_error(
                self.key("accept_unsigned"),
                f"only {list(self.ALLOWED_UNSIGNED)} may be accepted unsigned (commands never are), got {bad}",
            )


@dataclass(frozen=True)
class ParserParams(ParamsBase):
    _section: ClassVar[str] = "parser"
    reorder_window: int = spec(
        "int", ge=0, le=127, doc="a frame up to this many sequence numbers behind the newest is late: dropped"
    )
    max_datagrams_per_poll: int = spec(
        "int", ge=1, doc="UDP datagrams parsed per poll (the reply peer's first); the rest are shed"
    )
    max_bytes_per_poll: int = spec(
        "int", ge=1024, unit="bytes", doc="UDP bytes parsed per poll; datagrams beyond it are shed"
    )


@dataclass(frozen=True)
class LinkParams(ParamsBase):
    name: str = spec("str")
    description: str = spec("str")
    identity: IdentityParams = section()
    peer: PeerParams = section()
    transport: TransportParams = section()
    timing: TimingParams = section()
    timesync: TimesyncParams = section()
    signing: SigningParams = section()
    parser: ParserParams = section()

    @property
    def signing_enabled(self) -> bool:
        return bool(self.signing.key_file)

    def key_path(self) -> Path | None:
        """The signing key file as an absolute path (relative paths are relative to the file that
        set ``signing.key_file``), or None when signing is off."""
        if not self.signing.key_file:
            return None
        p = Path(self.signing.key_file).expanduser()
        if not p.is_absolute():
            src = getattr(self, "_key_source", None) or self.source
            base = Path(src).parent if src != "<in-memory>" else Path.cwd()
            p = base / p
        return p

    def timestamp_path(self) -> Path | None:
        """The signing timestamp file as an absolute path (``''`` = the key file's path +
        ``.timestamps``; relative paths are relative to the file that set
        ``signing.timestamp_file``), or None when signing is off."""
        key = self.key_path()
        if key is None:
            return None
        if not self.signing.timestamp_file:
            return key.with_name(key.name + ".timestamps")
        p = Path(self.signing.timestamp_file).expanduser()
        if not p.is_absolute():
            src = getattr(self, "_timestamp_source", None) or self.source
            base = Path(src).parent if src != "<in-memory>" else Path.cwd()
            p = base / p
        return p


def load_signing_key(path: str | Path) -> bytes:
    """Read and check a signing key file; returns the 32-byte key.

    Raises :class:`ParameterError` (file = the key file, key = ``signing.key_file``) if the file
    is missing, accessible by group or others, or does not hold exactly 32 bytes (raw) or 64
    hexadecimal characters.
    """
    path = Path(path)
    key = "signing.key_file"
    try:
        st = path.stat()
    except FileNotFoundError:
        raise ParameterError(path, key, "signing key file not found") from None
    if not stat.S_ISREG(st.st_mode):
        raise ParameterError(path, key, "signing key must be a regular file")
    mode = stat.S_IMODE(st.st_mode)
    if mode & 0o077:
        raise ParameterError(
            path,
            key,
            f"signing key file must not be accessible by group or others (mode {mode:04o}); run: chmod 600 {path}",
        )
    with open(path, "rb") as fh:
        data = fh.read(SIGNING_KEY_LEN * 2 + 3)
    if len(data) == SIGNING_KEY_LEN:
        return data
    text = data.strip()
    if len(text) == 2 * SIGNING_KEY_LEN:
        try:
            return bytes.fromhex(text.decode("ascii"))
        except (UnicodeDecodeError, ValueError):
            pass
    raise ParameterError(
        path,
        key,
        f"signing key must be exactly {SIGNING_KEY_LEN} raw bytes or {2 * SIGNING_KEY_LEN} hex characters",
    )


def write_signing_key(path: str | Path, key: bytes | None = None) -> bytes:
    """Create a key file (mode 0600, hex) with ``key`` or 32 random bytes; returns the key."""
    key = os.urandom(SIGNING_KEY_LEN) if key is None else key
    if len(key) != SIGNING_KEY_LEN:
        raise ValueError(f"signing key must be {SIGNING_KEY_LEN} bytes, got {len(key)}")
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    try:
        os.fchmod(fd, 0o600)
        os.write(fd, key.hex().encode("ascii") + b"\n")
    finally:
        os.close(fd)
    return key


def load_link(name_or_path: str | Path) -> LinkParams:
    """Load ``params/link/<name>.toml`` (or a path)."""
    from .core import read_toml_layered

    path = resolve_param_file("link", name_or_path)
    params = load_params(LinkParams, path)
    # Remember which file set signing.key_file, so a relative key path resolves against it.
    loaded = read_toml_layered(path)
    src = loaded.sources.get("signing.key_file")
    object.__setattr__(params, "_key_source", str(src) if src else None)
    src = loaded.sources.get("signing.timestamp_file")
    object.__setattr__(params, "_timestamp_source", str(src) if src else None)
    return params
