"""mavgen's C headers of the DSAM dialect, committed under ``firmware/mavlink/``.

    python tools/firmware_regen.py regen    # rewrite firmware/mavlink/ from dsam.xml
    python tools/firmware_regen.py check    # exit 1 if the committed headers differ

Generation is pymavlink's ``mavgen`` (``--lang=C --wire-protocol=2.0``, schema validation on,
no strict units: see ``dsam_companion/io/dialect/__init__.py`` for why) on ``dsam.xml`` beside
the installed pymavlink's ``common.xml``, ``standard.xml`` and ``minimal.xml``, exactly as the
Python module is generated. One line is normalised: mavgen writes the day of generation into
every ``version.h`` (``MAVLINK_BUILD_DATE``); it is replaced by :data:`BUILD_DATE` so the output
depends only on the XML and the pymavlink version, and ``tests/firmware`` can compare it byte
for byte.
"""

from __future__ import annotations

import argparse
import contextlib
import filecmp
import io
import re
import shutil
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
OUT_DIR = ROOT / "firmware" / "mavlink"
BUILD_DATE = "pinned by tools/firmware_regen.py"
_DATE_RE = re.compile(rb'^#define MAVLINK_BUILD_DATE ".*"$', re.MULTILINE)


def generate(out_dir: Path) -> Path:
    """Run mavgen (C, MAVLink 2) on dsam.xml into ``out_dir`` (replaced) and return it."""
    from pymavlink.generator import mavgen, mavparse

    from dsam_companion.io import dialect

    src = dialect._pymavlink_v20_dir()
    out_dir = Path(out_dir)
    with tempfile.TemporaryDirectory(prefix="dsam_mavgen_c_") as tmp:
        tmpdir = Path(tmp)
        for name in ("common.xml", "standard.xml", "minimal.xml"):
            shutil.copyfile(src / name, tmpdir / name)
        xml_copy = tmpdir / "dsam.xml"
        shutil.copyfile(dialect.XML_PATH, xml_copy)
        gen = tmpdir / "out"
        opts = mavgen.Opts(str(gen), wire_protocol=mavparse.PROTOCOL_2_0, language="C", validate=True)
        log = io.StringIO()
        try:
            with contextlib.redirect_stdout(log), contextlib.redirect_stderr(log):
                ok = mavgen.mavgen(opts, [str(xml_copy)])
        except SystemExit as exc:
            raise RuntimeError(f"mavgen rejected dsam.xml: {exc}\n{log.getvalue()}") from None
        if not ok or not (gen / "dsam" / "mavlink.h").is_file():
            raise RuntimeError(f"mavgen failed on dsam.xml:\n{log.getvalue()}")
        for version_h in gen.glob("*/version.h"):
            text = version_h.read_bytes()
            new, n = _DATE_RE.subn(f'#define MAVLINK_BUILD_DATE "{BUILD_DATE}"'.encode(), text)
            if n != 1:
                raise RuntimeError(f"{version_h.name}: expected one MAVLINK_BUILD_DATE line, found {n}")
            version_h.write_bytes(new)
        if out_dir.exists():
            shutil.rmtree(out_dir)
        shutil.copytree(gen, out_dir)
    return out_dir


def differences(committed: Path, fresh: Path) -> list[str]:
    """Relative paths that are missing, extra or different between two trees."""
    a = {p.relative_to(committed).as_posix() for p in committed.rglob("*") if p.is_file()}
    b = {p.relative_to(fresh).as_posix() for p in fresh.rglob("*") if p.is_file()}
    out = [f"missing in committed: {p}" for p in sorted(b - a)]
    out += [f"not generated: {p}" for p in sorted(a - b)]
    out += [
        f"differs: {p}" for p in sorted(a & b) if not filecmp.cmp(committed / p, fresh / p, shallow=False)
    ]
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("action", choices=["regen", "check"])
    args = ap.parse_args(argv)
    if args.action == "regen":
        print(f"wrote {generate(OUT_DIR)}")
        return 0
    with tempfile.TemporaryDirectory() as tmp:
        diff = differences(OUT_DIR, generate(Path(tmp) / "mavlink"))
    for line in diff:
        print(line)
    if diff:
        print("firmware/mavlink is out of date: run `python tools/firmware_regen.py regen`")
        return 1
    print("firmware/mavlink is up to date")
    return 0


if __name__ == "__main__":
    sys.exit(main())
