"""The lockstep protocol's wire format lives in :mod:`dsam_companion.io.lockstep` (one home for
both sides); this module re-exports it for the SITL."""

from dsam_companion.io.lockstep import (  # noqa: F401
    NAME_ACK,
    NAME_MOCAP,
    ack_message,
    from_int32,
    mocap_announce_message,
    parse,
    to_int32,
)

__all__ = [
    "NAME_ACK",
    "NAME_MOCAP",
    "ack_message",
    "from_int32",
    "mocap_announce_message",
    "parse",
    "to_int32",
]
