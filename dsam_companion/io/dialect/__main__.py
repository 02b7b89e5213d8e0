"""``python -m dsam_companion.io.dialect {regen,check,install,units}``."""

from __future__ import annotations

import argparse
import difflib
import sys
import tempfile
from pathlib import Path

from . import (
    GENERATED_PATH,
    STRICT_UNIT_EXCEPTIONS,
    XML_PATH,
    generate,
    install_dialect,
    pymavlink_version,
    regenerate,
    strict_unit_violations,
)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m dsam_companion.io.dialect", description=__doc__)
    ap.add_argument(
        "action",
        choices=["regen", "check", "install", "units"],
        help="regen: rewrite generated/dsam.py from dsam.xml; check: fail if it is out of date; "
        "install: copy the dialect into pymavlink's dialects/v20 (for mavlogdump.py --dialect dsam); "
        "units: list the fields mavgen --strict-units rejects; fails if any is not one of the explained rotor speeds",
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
    if args.action == "units":
        violations = strict_unit_violations()
        for line, name, message in violations:
            known = " (explained in dsam.xml)" if name in STRICT_UNIT_EXCEPTIONS else ""
            print(f"{XML_PATH}:{line}: {name}{known}: {message}")
        return 0 if all(name in STRICT_UNIT_EXCEPTIONS for _, name, _ in violations) else 1
    written = install_dialect()
    print("installed: " + (", ".join(str(p) for p in written) if written else "already up to date"))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
