"""Mocap link parameter set: the Zenoh sessions of the pose publisher and subscriber, the stream
(subject, key expression ``vicon/<subject>/pose``) and the receiver's validation rules.

One file describes both ends of one link: the publisher (the Vicon bridge on the vehicle, the SITL
in simulation) uses ``[publisher]``, the companion's subscriber uses ``[subscriber]``. Every
Zenoh setting we rely on is explicit here; nothing is left to Zenoh's defaults that would change
the topology (mode, endpoints, multicast scouting).
"""

from __future__ import annotations

import re
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

import numpy as np

from .core import (
    ParameterError,
    ParameterWarning,
    ParamsBase,
    load_params,
    param_error,
    param_warning,
    section,
    spec,
)
from .search import params_dir, resolve_param_file

# <proto>/<address>[?metadata][#config]; protocols Zenoh 1.x ships for our use.
_ENDPOINT_RE = re.compile(r"^(tcp|udp|tls|quic|unixsock-stream|ws)/[^\s/][^\s]*$")
_SUBJECT_RE = re.compile(r"^[A-Za-z0-9_\-.]+$")


def _check_endpoints(key: str, endpoints: tuple[str, ...]) -> None:
    for ep in endpoints:
        if not _ENDPOINT_RE.match(ep):
            raise param_error(
                key, f"{ep!r} is not a Zenoh endpoint '<proto>/<address>' (e.g. 'tcp/127.0.0.1:7447')"
            )
    if len(set(endpoints)) != len(endpoints):
        raise param_error(key, "endpoints must be unique")


@dataclass(frozen=True)
class ZenohSessionParams(ParamsBase):
    """One Zenoh session. ``mode`` "peer" or "client" (a client needs a router or a listening
    peer to connect to)."""

    _section: ClassVar[str] = "session"
    mode: str = spec("str", choices=("peer", "client"), doc="Zenoh node mode")
    listen_endpoints: tuple[str, ...] = spec("str_list", doc="endpoints this session listens on")
    connect_endpoints: tuple[str, ...] = spec("str_list", doc="endpoints this session connects to")
    multicast_scouting: bool = spec("bool", doc="Zenoh scouting/multicast/enabled")
    connect_retry_period_ms: int = spec(
        "int", ge=10, le=60000, unit="ms", doc="retry period while a connect endpoint is not reachable"
    )

    def check(self) -> None:
        _check_endpoints(self.key("listen_endpoints"), self.listen_endpoints)
        _check_endpoints(self.key("connect_endpoints"), self.connect_endpoints)
        if self.mode == "client" and not self.connect_endpoints and not self.multicast_scouting:
            raise param_error(
                self.key("connect_endpoints"),
                "a client without multicast scouting needs at least one connect endpoint",
            )
        if self.mode == "client" and self.listen_endpoints:
            raise param_error(self.key("listen_endpoints"), "a Zenoh client does not listen; leave it empty")
        if not self.multicast_scouting and not self.listen_endpoints and not self.connect_endpoints:
            raise param_error(
                self.key("connect_endpoints"),
                "without multicast scouting the session needs a listen or a connect endpoint, "
                "otherwise it can never meet its peer",
            )


@dataclass(frozen=True)
class PublisherSessionParams(ZenohSessionParams):
    _section: ClassVar[str] = "publisher"


@dataclass(frozen=True)
class SubscriberSessionParams(ZenohSessionParams):
    _section: ClassVar[str] = "subscriber"


@dataclass(frozen=True)
class StreamParams(ParamsBase):
    _section: ClassVar[str] = "stream"
    subject: str = spec("str", doc="mocap subject name; the key expression is vicon/<subject>/pose")
    stale_timeout_s: float = spec(
        "float", gt=0.0, le=10.0, unit="s", doc="no valid pose for longer than this: the stream is stale"
    )
    quat_norm_tolerance: float = spec(
        "float", gt=0.0, le=0.1, doc="| |q| - 1 | above this: the payload is malformed (below: renormalised)"
    )
    restart_gap_frames: int = spec(
        "int",
        ge=1,
        doc="a frame number this far behind the newest is taken as a publisher restart, not as a late frame",
    )
    max_capture_lead_s: float = spec(
        "float",
        gt=0.0,
        le=10.0,
        unit="s",
        doc="a pose's capture time may run ahead of the arrival clock by this much since the newest pose "
        "(more: inconsistent, dropped)",
    )

    def check(self) -> None:
        if not _SUBJECT_RE.match(self.subject):
            raise param_error(
                self.key("subject"),
                f"must be a non-empty key-expression chunk of letters, digits, '_', '-', '.' (got {self.subject!r})",
            )


@dataclass(frozen=True)
class MocapCalibrationParams(ParamsBase):
    """The marker frame's orientation offset from the body frame: the mocap reports
    q_mocap = q_IB * q_off with R_off = R_z(yaw) R_y(pitch) R_x(roll) (the SITL's convention), and
    the companion removes it from every pose it receives. Measured from a hover log by
    ``dsam-companion calibrate-mocap LOGDIR --write FILE`` (yaw is not observable in a hover and is
    kept as written)."""

    _section: ClassVar[str] = "calibration"
    roll_offset_deg: float = spec("float", ge=-10.0, le=10.0, unit="deg")
    pitch_offset_deg: float = spec("float", ge=-10.0, le=10.0, unit="deg")
    yaw_offset_deg: float = spec("float", ge=-10.0, le=10.0, unit="deg")

    @property
    def offset_rpy_deg(self) -> tuple[float, float, float]:
        return (self.roll_offset_deg, self.pitch_offset_deg, self.yaw_offset_deg)


@dataclass(frozen=True)
class MocapParams(ParamsBase):
    name: str = spec("str")
    description: str = spec("str")
    stream: StreamParams = section()
    publisher: PublisherSessionParams = section()
    subscriber: SubscriberSessionParams = section()
    calibration: MocapCalibrationParams = section()

    @property
    def key_expr(self) -> str:
        return f"vicon/{self.stream.subject}/pose"

    def check(self) -> None:
        pub, sub = self.publisher, self.subscriber
        if not (pub.multicast_scouting and sub.multicast_scouting) and not (
            pub.connect_endpoints or sub.connect_endpoints
        ):
            param_warning(
                "subscriber.connect_endpoints",
                "neither side connects to the other and multicast scouting is off on at least one side: "
                "the two sessions can only meet through a third node",
            )
        if pub.mode == "client" and sub.mode == "client":
            param_warning("subscriber.mode", "two clients need a Zenoh router between them")


def load_mocap(name_or_path: str | Path) -> MocapParams:
    """Load ``params/mocap/<name>.toml`` (or a path)."""
    return load_params(MocapParams, resolve_param_file("mocap", name_or_path))


# --------------------------------------------------------------------------------------------
# The mocap bridge (dsam_companion/io/mocap_bridge.py): a real motion-capture system -> the link
# --------------------------------------------------------------------------------------------
# motioncapture's backends (its ``connect(type, options)``) and the bridge's own synthetic source.
MOTIONCAPTURE_BACKENDS = (
    "mock",
    "vicon",
    "optitrack",
    "optitrack_closed_source",
    "qualisys",
    "nokov",
    "vrpn",
    "motionanalysis",
    "fzmotion",
)
# "sitl": the SITL's arena stream (dsam-sitl --mocap-arena), options = { port = N }
BRIDGE_BACKENDS = (*MOTIONCAPTURE_BACKENDS, "synthetic", "sitl")
# Axis conventions of an arena (and of a rigid body's local axes), see MocapBridgeFrameParams.
AXIS_CONVENTIONS = ("z_up", "y_up")


@dataclass(frozen=True)
class MocapBridgeSourceParams(ParamsBase):
    """Where the poses come from: a ``motioncapture`` backend, or ``synthetic`` (poses on a
    fixed-rate grid, for tests, benchmarks and the loopback without hardware)."""

    _section: ClassVar[str] = "capture"
    backend: str = spec("str", choices=BRIDGE_BACKENDS, doc="motioncapture backend, or 'synthetic'")
    options: dict = spec(
        "table",
        doc="passed to motioncapture.connect(backend, options) as strings (e.g. hostname); "
        "must be empty for 'synthetic'",
    )
    rate_hz: float = spec(
        "float",
        gt=0.0,
        le=2000.0,
        unit="Hz",
        doc="the synthetic source's rate; for a motioncapture backend the system's frame rate, "
        "used to count frames it skipped (an interval over 1.5 periods)",
    )
    capture_latency_s: float = spec(
        "float",
        ge=0.0,
        le=0.5,
        unit="s",
        doc="exposure to frame delivery by motioncapture; the capture time is the delivery time minus this",
    )

    def check(self) -> None:
        for k, v in self.options.items():
            if not isinstance(v, (str, int, float, bool)):
                raise param_error(f"{self.key('options')}.{k}", "must be a string, number or boolean")
        if self.backend == "synthetic" and self.options:
            raise param_error(self.key("options"), "the synthetic source takes no options; leave it empty")
        if self.backend == "sitl":
            port = self.options.get("port")
            if isinstance(port, bool) or not isinstance(port, int) or not 0 < port < 65536:
                raise param_error(
                    f"{self.key('options')}.port", f"the arena stream's UDP port, 1..65535 (got {port!r})"
                )
        if self.backend == "mock":
            f = self.options.get("frequency", 100)  # motioncapture's default for the mock
            if isinstance(f, bool) or not isinstance(f, int) or f <= 0:
                raise param_error(
                    f"{self.key('options')}.frequency", f"the mock's rate: an integer > 0 Hz (got {f!r})"
                )
            if float(f) != self.rate_hz:
                raise param_error(
                    self.key("rate_hz"), f"must equal the mock's options.frequency ({f} Hz, default 100)"
                )


@dataclass(frozen=True)
class MocapBridgeFrameParams(ParamsBase):
    """The arena's frame A -> the project's world frame W (z up), and a rigid body's local axes
    B' (as defined in the mocap software) -> the project's body frame B (FLU).

    ``z_up``: x, y horizontal, z up (VICON, Qualisys): the identity. ``y_up``: x, y up, z
    (OptiTrack Motive's default; right-handed): a +90 deg rotation about x, so that
    (x, y, z)_W = (x, -z, y)_A. Then a yaw of ``yaw_world_arena_deg`` about W's z and the arena
    origin at ``p_world_arena_m``:  p_W = p_world_arena + R_yaw R_axes p_A,
    q_WB = q_yaw * q_axes(arena) * q_AB' * conj(q_axes(body)).
    """

    _section: ClassVar[str] = "frame"
    arena_axes: str = spec("str", choices=AXIS_CONVENTIONS, doc="axis convention of the arena frame")
    body_axes: str = spec(
        "str", choices=AXIS_CONVENTIONS, doc="axis convention of the rigid bodies' local axes"
    )
    yaw_world_arena_deg: float = spec(
        "float", ge=-180.0, le=180.0, unit="deg", doc="yaw of the (z-up) arena axes in the world frame"
    )
    p_world_arena_m: np.ndarray = spec("array", shape=(3,), unit="m", doc="arena origin in the world frame")


@dataclass(frozen=True)
class MocapBridgeParams(ParamsBase):
    """A bridge file (``params/mocap/bridge_*.toml``): the source, the subject -> key mapping,
    the frame conversion, and the link file whose ``[publisher]`` session the bridge opens."""

    name: str = spec("str")
    description: str = spec("str")
    link: str = spec(
        "str",
        doc="the mocap link: a name under params/mocap/ or a .toml path relative to this file; "
        "the bridge opens its [publisher] session",
    )
    subjects: dict = spec(
        "table", doc="mocap rigid-body name -> our subject; published on vicon/<subject>/pose"
    )
    stats_period_s: float = spec(
        "float", gt=0.0, le=3600.0, unit="s", doc="period of the rate / drop / latency log line"
    )
    capture: MocapBridgeSourceParams = section()
    frame: MocapBridgeFrameParams = section()

    def check(self) -> None:
        if not self.subjects:
            raise param_error("subjects", "map at least one mocap rigid body to a subject")
        for body, subject in self.subjects.items():
            if not body:
                raise param_error("subjects", "a rigid-body name must not be empty")
            if not isinstance(subject, str) or not _SUBJECT_RE.match(subject):
                raise param_error(
                    f"subjects.{body}",
                    "must be a subject: a non-empty key-expression chunk of letters, digits, '_', "
                    f"'-', '.' (got {subject!r})",
                )
        values = list(self.subjects.values())
        dup = sorted({s for s in values if values.count(s) > 1})
        if dup:
            raise param_error("subjects", f"two rigid bodies on one key would interleave streams: {dup}")
        if self.capture.backend == "mock":
            declared = _mock_body_names(str(self.capture.options.get("rigid_bodies", "")))
            missing = sorted(set(self.subjects) - set(declared))
            if missing:
                param_warning("subjects", f"the mock declares no rigid body {missing}: published as occluded")


def _mock_body_names(rigid_bodies: str) -> list[str]:
    """Names in the mock's ``rigid_bodies`` option, ``name(x,y,z,qw,qx,qy,qz);...``."""
    return [part.split("(", 1)[0].strip() for part in rigid_bodies.split(";") if "(" in part]


@dataclass(frozen=True)
class MocapBridgeSetup:
    """A loaded bridge file and the link file it names."""

    bridge: MocapBridgeParams
    link: MocapParams


def load_mocap_bridge(name_or_path: str | Path) -> MocapBridgeSetup:
    """Load ``params/mocap/<name>.toml`` (or a path) as a bridge file, and the link it names."""
    path = resolve_param_file("mocap", name_or_path)
    bridge = load_params(MocapBridgeParams, path)
    link_ref = bridge.link
    if link_ref.endswith(".toml"):
        link_path = Path(link_ref) if Path(link_ref).is_absolute() else Path(bridge.source).parent / link_ref
        if not link_path.is_file():
            raise ParameterError(bridge.source, "link", f"file not found: {link_path}")
    else:
        link_path = params_dir() / "mocap" / f"{link_ref}.toml"
        if not link_path.is_file():
            available = sorted(q.stem for q in (params_dir() / "mocap").glob("*.toml"))
            raise ParameterError(
                bridge.source, "link", f"no mocap link file named {link_ref!r}; available: {available}"
            )
    link = load_mocap(link_path)
    if link.stream.subject not in bridge.subjects.values():
        warnings.warn(
            ParameterWarning(
                bridge.source,
                "subjects",
                f"no rigid body is mapped to the link's subject {link.stream.subject!r}: "
                "the companion reading that link would get nothing",
            ),
            stacklevel=2,
        )
    return MocapBridgeSetup(bridge, link)
