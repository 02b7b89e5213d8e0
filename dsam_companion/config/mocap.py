"""Mocap link parameter set: the Zenoh sessions of the pose publisher and subscriber, the stream
(subject, key expression ``vicon/<subject>/pose``) and the receiver's validation rules.

One file describes both ends of one link: the publisher (the Vicon bridge on the vehicle, the SITL
in simulation) uses ``[publisher]``, the companion's subscriber uses ``[subscriber]``. Every
Zenoh setting we rely on is explicit here; nothing is left to Zenoh's defaults that would change
the topology (mode, endpoints, multicast scouting).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

from .core import ParamsBase, load_params, param_error, param_warning, resolve_param_file, section, spec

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
class MocapParams(ParamsBase):
    name: str = spec("str")
    description: str = spec("str")
    stream: StreamParams = section()
    publisher: PublisherSessionParams = section()
    subscriber: SubscriberSessionParams = section()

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
