"""The firmware's mavgen headers are mavgen's output byte for byte; every C program compiles
without a single warning under -Wall -Wextra -Werror -std=c99; the core's C unit tests pass."""

from __future__ import annotations

import subprocess
import sys

from .conftest import FW, PROGRAMS, ROOT, compile_program

sys.path.insert(0, str(ROOT / "tools"))
import firmware_regen  # noqa: E402


def test_committed_c_headers_are_mavgens_output_byte_for_byte(tmp_path):
    fresh = firmware_regen.generate(tmp_path / "mavlink")
    diff = firmware_regen.differences(firmware_regen.OUT_DIR, fresh)
    assert diff == [], "run `python tools/firmware_regen.py regen`:\n" + "\n".join(diff[:40])
    assert (fresh / "dsam" / "mavlink_msg_dsam_sensor.h").is_file()
    # the one normalised line: the day of generation
    assert f'"{firmware_regen.BUILD_DATE}"' in (fresh / "dsam" / "version.h").read_text()


def test_c_headers_carry_the_pinned_crc_extras():
    from tests.io.test_dialect import PINNED_CRC_EXTRA, PINNED_IDS

    for name, crc in PINNED_CRC_EXTRA.items():
        h = (FW / "mavlink" / "dsam" / f"mavlink_msg_{name.lower()}.h").read_text()
        assert f"#define MAVLINK_MSG_ID_{name}_CRC {crc}\n" in h
        assert f"#define MAVLINK_MSG_ID_{name} {PINNED_IDS[name]}\n" in h


def test_every_program_compiles_without_warnings(tmp_path):
    for name in PROGRAMS:
        r = compile_program(name, tmp_path)
        assert r.returncode == 0 and r.stderr == "", f"{name}:\n{r.stderr}"


def test_a_warning_fails_the_build(tmp_path):
    """The flags are live: a C file with an unused variable does not build."""
    bad = tmp_path / "bad.c"
    bad.write_text('#include "fc_core.h"\nint main(void) { int unused; return 0; }\n')
    from .conftest import CFLAGS, INCLUDES

    r = subprocess.run(
        ["gcc", *CFLAGS, *INCLUDES, str(bad), "-o", str(tmp_path / "bad")], capture_output=True
    )
    assert r.returncode != 0 and b"unused" in r.stderr


def test_core_unit_tests_pass(fw_bin):
    r = subprocess.run([fw_bin["test_fc_core"]], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stdout + r.stderr
    n = int(r.stdout.split()[0])
    assert n >= 200 and r.stdout.strip().endswith("0 failed"), r.stdout
