"""The DSAM dialect: regeneration is exact, CRC_EXTRA values are pinned and recomputed from the
XML by the MAVLink spec's algorithm, ids are free, and every custom message round-trips."""

from __future__ import annotations

import difflib
import importlib.util
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dsam_companion.io import dialect as dialect_pkg
from dsam_companion.io.dialect.generated import dsam
from dsam_companion.io.mavlink import (
    MavlinkCodec,
    controller_status_msg,
    decode_joint_cmd,
    decode_rotor_cmd,
    decode_sensor,
    joint_position_cmd,
    rotor_speed_cmd,
    sensor_msg,
)

# CRC_EXTRA of our messages. They change only when a message's name, fields, types or field
# order change, and then every peer must be rebuilt: change these constants deliberately.
PINNED_CRC_EXTRA = {
    "DSAM_ROTOR_SPEED_CMD": 225,
    "DSAM_JOINT_POSITION_CMD": 210,
    "DSAM_SENSOR": 133,
    "DSAM_CONTROLLER_STATUS": 26,
}
PINNED_IDS = {
    "DSAM_ROTOR_SPEED_CMD": 28400,
    "DSAM_JOINT_POSITION_CMD": 28401,
    "DSAM_SENSOR": 28402,
    "DSAM_CONTROLLER_STATUS": 28403,
}
_TYPE_SIZE = {"char": 1, "uint8_t": 1, "int8_t": 1, "uint16_t": 2, "int16_t": 2, "uint32_t": 4}
_TYPE_SIZE |= {"int32_t": 4, "float": 4, "uint64_t": 8, "int64_t": 8, "double": 8}


def _xml_messages() -> dict[str, ET.Element]:
    root = ET.parse(dialect_pkg.XML_PATH).getroot()
    return {m.get("name"): m for m in root.find("messages")}


def test_regenerated_module_is_identical_to_the_committed_one(tmp_path: Path) -> None:
    fresh = dialect_pkg.generate(tmp_path / "dsam.py").read_bytes()
    committed = dialect_pkg.GENERATED_PATH.read_bytes()
    if fresh != committed:
        diff = difflib.unified_diff(
            committed.decode().splitlines(),
            fresh.decode().splitlines(),
            "committed",
            "regenerated",
            lineterm="",
        )
        pytest.fail(
            f"{dialect_pkg.GENERATED_PATH} differs from mavgen's output (pymavlink "
            f"{dialect_pkg.pymavlink_version()}); run `python -m dsam_companion.io.dialect regen`:\n"
            + "\n".join(list(diff)[:60])
        )


def test_generation_rejects_an_invalid_xml_with_a_clear_error(tmp_path: Path) -> None:
    bad = tmp_path / "bad.xml"
    bad.write_text('<?xml version="1.0"?><mavlink><include>common.xml</include><messages>'
                   '<message id="28400" name="X"><field type="notatype" name="a">a</field></message>'
                   "</messages></mavlink>")  # fmt: skip
    with pytest.raises(dialect_pkg.DialectGenerationError, match="bad.xml"):
        dialect_pkg.generate(tmp_path / "out.py", bad)


def _crc_extra_from_xml(msg: ET.Element) -> int:
    """CRC_EXTRA by the MAVLink serialization spec, computed from the XML alone."""
    fields = []
    for child in msg:
        if child.tag == "extensions":
            break  # extension fields are not part of CRC_EXTRA (we have none)
        if child.tag == "field":
            fields.append(child)
    fields.sort(key=lambda f: -_TYPE_SIZE[f.get("type").split("[")[0]])  # stable: wire order

    crc = 0xFFFF

    def acc(data: bytes) -> None:
        nonlocal crc
        for b in data:
            tmp = b ^ (crc & 0xFF)
            tmp = (tmp ^ (tmp << 4)) & 0xFF
            crc = ((crc >> 8) ^ (tmp << 8) ^ (tmp << 3) ^ (tmp >> 4)) & 0xFFFF

    acc(msg.get("name").encode() + b" ")
    for f in fields:
        t = f.get("type")
        base, _, rest = t.partition("[")
        acc(base.encode() + b" " + f.get("name").encode() + b" ")
        if rest:
            acc(bytes([int(rest.rstrip("]"))]))
    return (crc & 0xFF) ^ (crc >> 8)


def test_crc_extras_are_pinned_and_match_the_spec_algorithm() -> None:
    xml = _xml_messages()
    assert set(xml) == set(PINNED_CRC_EXTRA)
    for name, pinned in PINNED_CRC_EXTRA.items():
        cls = dsam.mavlink_map[getattr(dsam, f"MAVLINK_MSG_ID_{name}")]
        assert cls.msgname == name
        assert cls.crc_extra == pinned, f"{name}: CRC_EXTRA changed to {cls.crc_extra} (pinned {pinned})"
        assert _crc_extra_from_xml(xml[name]) == pinned


def test_message_ids_are_in_our_block_and_unused_by_every_installed_public_dialect() -> None:
    ours = {int(m.get("id")) for m in _xml_messages().values()}
    assert ours == set(PINNED_IDS.values())
    assert ours <= set(dialect_pkg.MSG_ID_BLOCK)
    assert min(ours) > 255  # MAVLink 2 only: the ids need the 3-byte field
    import pymavlink.dialects.v20 as pv20

    public = Path(pv20.__file__).parent
    xmls = [p for p in public.glob("*.xml") if p.name != "dsam.xml"]
    assert len(xmls) >= 10
    for p in xmls:
        msgs = ET.parse(p).getroot().find("messages")
        used = {int(m.get("id")) for m in (msgs if msgs is not None else [])}
        clash = used & set(dialect_pkg.MSG_ID_BLOCK)
        assert not clash, f"{p.name} uses ids {sorted(clash)} of our block"


def test_every_custom_field_carries_its_unit_or_is_an_id_or_bitmask() -> None:
    unitless_ok = {
        "target_system",
        "target_component",
        "status_flags",
        "state",
        "failsafe_flags",
        "deadline_misses",
        "ekf_rejected_poses",  # counts
        "ekf_reanchors",
        "ekf_nis_mean",  # a normalised innovation squared: dimensionless
    }
    for name, msg in _xml_messages().items():
        for f in msg.iter("field"):
            if f.get("name") in unitless_ok:
                continue
            unit = f.get("units")
            assert unit, f"{name}.{f.get('name')} has no units attribute"
            suffix = {"us": "_us", "ms": "_ms", "rad/s": "_rad_s", "m/s/s": "_m_s2", "rad": "_rad", "m": "_m"}
            suffix["drad/s"] = "_decirad_s"
            assert f.get("name").endswith(suffix[unit]), (
                f"{name}.{f.get('name')}: name must end with the unit"
            )


# ---------------------------------------------------------------------------------------------
# Round trips
# ---------------------------------------------------------------------------------------------
f32 = st.floats(width=32, allow_nan=False, allow_infinity=False)
u8 = st.integers(0, 255)
u16 = st.integers(0, 65535)
u32 = st.integers(0, 2**32 - 1)


def _roundtrip(msg: dsam.MAVLink_message) -> dsam.MAVLink_message:
    tx = MavlinkCodec(7, 42)
    rx = MavlinkCodec(1, 191)
    frame = tx.encode(msg)
    out = rx.feed(frame)
    assert len(out) == 1 and rx.stats.bytes_accepted == len(frame)
    m = out[0]
    assert (m.get_srcSystem(), m.get_srcComponent(), m.get_msgId()) == (7, 42, msg.id)
    return m


def _same(a: object, b: object) -> bool:
    return np.array_equal(np.asarray(a, dtype=np.float32), np.asarray(b, dtype=np.float32))


@settings(max_examples=60, deadline=None)
@given(u8, u8, u32, st.lists(u16, min_size=4, max_size=4))
def test_rotor_speed_cmd_round_trip(ts: int, tc: int, t_us: int, w: list[int]) -> None:
    m = _roundtrip(dsam.MAVLink_dsam_rotor_speed_cmd_message(ts, tc, t_us, w))
    assert (m.target_system, m.target_component, m.sample_time_us, list(m.rotor_speed_cmd_decirad_s)) == (
        ts,
        tc,
        t_us,
        w,
    )


@settings(max_examples=60, deadline=None)
@given(u8, u8, u32, st.lists(f32, min_size=2, max_size=2))
def test_joint_position_cmd_round_trip(ts: int, tc: int, t_us: int, q: list[float]) -> None:
    m = _roundtrip(dsam.MAVLink_dsam_joint_position_cmd_message(ts, tc, t_us, q))
    assert (m.target_system, m.target_component, m.sample_time_us) == (ts, tc, t_us)
    assert _same(m.joint_pos_cmd_rad, q)


@settings(max_examples=60, deadline=None)
@given(
    u32,
    st.lists(f32, min_size=3, max_size=3),
    st.lists(f32, min_size=3, max_size=3),
    st.lists(u16, min_size=4, max_size=4),
    st.lists(f32, min_size=2, max_size=2),
    u8,
)
def test_sensor_round_trip(t_us: int, g: list, a: list, w: list, q: list, flags: int) -> None:
    m = _roundtrip(dsam.MAVLink_dsam_sensor_message(t_us, g, a, w, q, flags))
    assert m.sample_time_us == t_us and m.status_flags == flags and list(m.rotor_speed_decirad_s) == w
    assert (
        _same(m.gyro_body_rad_s, g) and _same(m.specific_force_body_m_s2, a) and _same(m.joint_angle_rad, q)
    )


@settings(max_examples=60, deadline=None)
@given(u32, u8, u16, f32, f32, f32, u16)
def test_controller_status_round_trip(
    t_ms: int, state: int, ff: int, e: float, lat: float, solve: float, miss: int
) -> None:
    m = _roundtrip(dsam.MAVLink_dsam_controller_status_message(t_ms, state, ff, e, lat, solve, miss))
    assert (m.time_boot_ms, m.state, m.failsafe_flags, m.deadline_misses) == (t_ms, state, ff, miss)
    assert _same([m.ee_pos_err_m, m.tick_latency_ms, m.nmpc_solve_ms], [e, lat, solve])


@settings(max_examples=60, deadline=None)
@given(
    st.lists(st.floats(0.0, 6553.4), min_size=4, max_size=4),
    st.lists(st.floats(-3.2, 3.2), min_size=2, max_size=2),
)
def test_si_helpers_round_trip_within_wire_resolution(w_rad_s: list[float], q_rad: list[float]) -> None:
    t_us = 2**32 + 1234  # wraps to 1234 on the wire
    rc = decode_rotor_cmd(_roundtrip(rotor_speed_cmd(1, 1, t_us, w_rad_s)))
    assert rc.sample_time_us == 1234
    assert np.all(np.abs(rc.rotor_speed_rad_s - np.array(w_rad_s)) <= 0.05 + 1e-9)  # 0.1 rad/s steps
    jc = decode_joint_cmd(_roundtrip(joint_position_cmd(1, 1, 5, q_rad)))
    assert np.allclose(jc.joint_pos_rad, q_rad, rtol=1e-6, atol=1e-7)
    s = decode_sensor(_roundtrip(sensor_msg(7, [0.1, -0.2, 0.3], [0.0, 0.1, 9.81], w_rad_s, q_rad, 5)))
    assert np.all(np.abs(s.rotor_speed_rad_s - np.array(w_rad_s)) <= 0.05 + 1e-9)
    assert np.allclose(s.specific_force_body_mps2, [0.0, 0.1, 9.81], rtol=1e-6)
    cs = _roundtrip(controller_status_msg(10, 6, 3, 0.01, 0.5, 3.0, 2))
    assert (cs.state, cs.failsafe_flags, cs.deadline_misses) == (6, 3, 2)


def test_trailing_zero_truncation_shortens_frames_and_decodes_back_to_zeros() -> None:
    """MAVLink 2 drops trailing zero payload bytes: a disarmed sensor frame (flags 0, rotors 0)
    is shorter on the wire than the 45-byte payload, and decodes to the same values."""
    full = sensor_msg(1, [0.1, 0.2, 0.3], [0, 0, 9.81], [100, 100, 100, 100], [0.1, 0.2], 1)
    zero_tail = sensor_msg(1, [0.1, 0.2, 0.3], [0, 0, 9.81], [0, 0, 0, 0], [0.1, 0.2], 0)
    tx = MavlinkCodec(1, 1)
    f_full, f_zero = tx.encode(full), tx.encode(zero_tail)
    size = dsam.MAVLink_dsam_sensor_message.unpacker.size
    assert size == 45 and len(f_full) == 10 + 45 + 2
    assert len(f_zero) == 10 + 45 - 9 + 2  # 4 x uint16 rotors + 1 flags byte stripped
    m = MavlinkCodec(2, 2).feed(f_zero)[0]
    assert list(m.rotor_speed_decirad_s) == [0, 0, 0, 0] and m.status_flags == 0
    assert _same(m.joint_angle_rad, [0.1, 0.2])


def test_install_dialect_writes_module_and_xml_idempotently(tmp_path: Path) -> None:
    written = dialect_pkg.install_dialect(tmp_path)
    assert sorted(p.name for p in written) == ["dsam.py", "dsam.xml"]
    assert (tmp_path / "dsam.py").read_bytes() == dialect_pkg.GENERATED_PATH.read_bytes()
    assert dialect_pkg.dialect_installed(tmp_path)
    assert dialect_pkg.install_dialect(tmp_path) == []
    (tmp_path / "dsam.py").write_text("# stale\n")
    assert not dialect_pkg.dialect_installed(tmp_path)
    assert [p.name for p in dialect_pkg.install_dialect(tmp_path)] == ["dsam.py"]


def test_strict_units_reject_exactly_the_explained_rotor_speed_fields(tmp_path: Path) -> None:
    """mavgen --strict-units has no 0.1 rad/s unit: only the two drad/s fields fail, they are
    the documented exceptions, and with a listed unit in their place the file passes strict
    generation with the same CRC_EXTRAs (the units attribute is not part of the wire)."""
    violations = dialect_pkg.strict_unit_violations()
    assert {name for _, name, _ in violations} == dialect_pkg.STRICT_UNIT_EXCEPTIONS
    assert len(violations) == 2 and all("'drad/s'" in msg for _, _, msg in violations)
    fields = {f.get("name"): f for m in _xml_messages().values() for f in m.iter("field")}
    for name in dialect_pkg.STRICT_UNIT_EXCEPTIONS:
        assert fields[name].get("units") == "drad/s" and "strict unit list" in fields[name].text
    assert "strict-units" in dialect_pkg.__doc__
    with pytest.raises(dialect_pkg.DialectGenerationError):
        dialect_pkg.generate(tmp_path / "strict.py", strict_units=True)
    relabelled = tmp_path / "relabelled.xml"
    relabelled.write_text(dialect_pkg.XML_PATH.read_text().replace('units="drad/s"', 'units="rad/s"'))
    assert dialect_pkg.strict_unit_violations(relabelled) == []
    out = dialect_pkg.generate(tmp_path / "relabelled.py", relabelled, strict_units=True)
    spec = importlib.util.spec_from_file_location("dsam_relabelled", out)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    for name, crc in PINNED_CRC_EXTRA.items():
        assert mod.mavlink_map[PINNED_IDS[name]].crc_extra == crc
