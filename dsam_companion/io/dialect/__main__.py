"""``python -m dsam_companion.io.dialect {regen,check,install}``."""

from __future__ import annotations

import argparse
import difflib
import sys
import tempfile
from pathlib import Path

from . import GENERATED_PATH, XML_PATH, generate, install_dialect, pymavlink_version, regenerate


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m dsam_companion.io.dialect", description=__doc__)
    ap.add_argument(
        "action",
        choices=["regen", "check", "install"],
        help="regen: rewrite generated/dsam.py from dsam.xml; check: fail if it is out of date; "
        "install: copy the dialect into pymavlink's dialects/v20 (for mavlogdump.py --dialect dsam)",
    )
    args = ap.parse_args(argv)
    if args.action == "regen":
        print(f"wrote {regenerate()} from {XML_PATH} (pymavlink {pymavlink_version()})")
        return 0
    if args.action == "check":
        with tempfile.TemporaryDirectory() as tmp:
            fresh = generate(Path(tmp) / "dsam.py").read_text().splitlines(keepends=True)
        committed = GENERATED_PATH.read_text().splitlines(keepends=True)
        diff = list(difflib.unified_diff(committed, fresh, str(GENERATED_PATH), "regenerated"))
        if diff:
            sys.stdout.writelines(diff[:200])
            print(f"\n{GENERATED_PATH} is out of date: run `python -m dsam_companion.io.dialect regen`")
            return 1
        print(f"{GENERATED_PATH} is up to date")
        return 0
    written = install_dialect()
    print("installed: " + (", ".join(str(p) for p in written) if written else "already up to date"))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
