"""Builds the firmware's C programs once per session with ``gcc -Wall -Wextra -Werror -std=c99``
(mavgen's headers through ``-isystem``, see firmware/README.md); a missing gcc fails the tests."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
FW = ROOT / "firmware"
CFLAGS = ["-Wall", "-Wextra", "-Werror", "-std=c99", "-O2"]
INCLUDES = ["-I", str(FW / "include"), "-isystem", str(FW / "mavlink")]
PROGRAMS = {
    "test_fc_core": ["test/test_fc_core.c", "src/fc_core.c"],
    "fc_host": ["host/fc_host.c", "src/fc_core.c", "src/dxl.c", "src/fc_land.c"],
    "dxl_tool": ["test/dxl_tool.c", "src/dxl.c"],
    "land_tool": ["test/land_tool.c", "src/fc_land.c"],
}


def compile_program(name: str, out_dir: Path) -> subprocess.CompletedProcess:
    gcc = shutil.which("gcc")
    if gcc is None:
        pytest.fail("gcc not found on PATH: the firmware tests need a C compiler")
    out = out_dir / name
    cmd = [gcc, *CFLAGS, *INCLUDES, *(str(FW / s) for s in PROGRAMS[name]), "-lm", "-o", str(out)]
    return subprocess.run(cmd, capture_output=True, text=True)


@pytest.fixture(scope="session")
def fw_bin(tmp_path_factory) -> dict[str, Path]:
    out_dir = tmp_path_factory.mktemp("fw_bin")
    bins = {}
    for name in PROGRAMS:
        r = compile_program(name, out_dir)
        if r.returncode != 0 or r.stderr.strip():
            pytest.fail(f"building {name} failed (or warned):\n{r.stderr}")
        bins[name] = out_dir / name
    return bins
