"""The DSAM MAVLink dialect: ``dsam.xml`` (includes common.xml) and its generated Python module.

The module ``generated/dsam.py`` is produced by pymavlink's own generator (``mavgen``, wire
protocol 2.0, language Python3) and committed; :func:`generate` reproduces it byte for byte
(``tests/io/test_dialect.py`` fails on any difference). After editing ``dsam.xml``::

    python -m dsam_companion.io.dialect regen      # rewrite generated/dsam.py
    python -m dsam_companion.io.dialect install    # make `mavlogdump.py --dialect dsam` work

``common.xml`` (and the files it includes) are taken from the installed pymavlink, so the
generated module is tied to pymavlink's message definitions; a pymavlink upgrade that
changes them shows up as a regeneration difference.

pymavlink's tools (``mavlogdump.py --dialect dsam``, ``mavutil.set_dialect("dsam")``) import
dialects as ``pymavlink.dialects.v20.<name>``; :func:`install_dialect` copies the committed
module and the XML into that package directory (idempotent, atomic replace).

Units and ``mavgen --strict-units``: the rotor-speed fields (``DSAM_ROTOR_SPEED_CMD
.rotor_speed_cmd_decirad_s``, ``DSAM_SENSOR.rotor_speed_decirad_s``) carry ``units="drad/s"``
(0.1 rad/s per count), which is not in the ``SI_Unit`` list of pymavlink's ``mavschema.xsd``.
No listed unit is 0.1 rad/s: the angular-rate units there are rad/s, mrad/s, deg/s, ddeg/s,
cdeg/s and rpm, and the ``multiplier`` attribute allows only 1E-2, 2E-3 and 360/255. Moving
the wire to a listed unit would change every value the peers send and, in a uint16, either
cut the range below the rotors' speeds (ddeg/s ends at 114 rad/s, mrad/s at 65 rad/s) or
the resolution (1 rad/s, 1 rpm = 0.105 rad/s). So the wire stays as it is, generation runs
without strict units (mavgen's default), and :func:`strict_unit_violations` reports exactly
those two fields (``tests/io/test_dialect.py`` asserts that nothing else fails).
"""

from __future__ import annotations

import contextlib
import io
import os
import shutil
import tempfile
from pathlib import Path

DIALECT_NAME = "dsam"
DIALECT_DIR = Path(__file__).resolve().parent
XML_PATH = DIALECT_DIR / "dsam.xml"
GENERATED_PATH = DIALECT_DIR / "generated" / "dsam.py"

# Message ids of the block reserved by dsam.xml.
MSG_ID_BLOCK = range(28400, 28410)

# The fields whose units mavgen --strict-units rejects, for the reason in the module doc.
STRICT_UNIT_EXCEPTIONS = frozenset({"rotor_speed_cmd_decirad_s", "rotor_speed_decirad_s"})


class DialectGenerationError(RuntimeError):
    """mavgen refused the XML (validation or parse error); the message carries mavgen's output."""


def _pymavlink_v20_dir() -> Path:
    import pymavlink.dialects.v20 as v20

    return Path(v20.__file__).resolve().parent


def pymavlink_version() -> str:
    from importlib.metadata import version

    return version("pymavlink")


def generate(output: str | Path, xml: str | Path = XML_PATH, *, strict_units: bool = False) -> Path:
    """Run pymavlink's mavgen (wire protocol 2.0, Python3) on ``xml`` and write ``output``.

    ``strict_units=True`` is ``mavgen --strict-units``: every ``units`` attribute must be in the
    schema's list, which the committed dialect does not pass (see the module doc).

    The XML is copied into a scratch directory beside pymavlink's installed ``common.xml``,
    ``standard.xml`` and ``minimal.xml`` (its includes), so generation does not depend on the
    current directory and the result names only file basenames.
    """
    from pymavlink.generator import mavgen, mavparse

    output = Path(output)
    src = _pymavlink_v20_dir()
    with tempfile.TemporaryDirectory(prefix="dsam_mavgen_") as tmp:
        tmpdir = Path(tmp)
        for name in ("common.xml", "standard.xml", "minimal.xml"):
            shutil.copyfile(src / name, tmpdir / name)
        xml_copy = tmpdir / f"{DIALECT_NAME}.xml"
        shutil.copyfile(xml, xml_copy)
        out_tmp = tmpdir / f"{DIALECT_NAME}.py"
        opts = mavgen.Opts(
            str(out_tmp),
            wire_protocol=mavparse.PROTOCOL_2_0,
            language="Python3",
            validate=True,
            strict_units=strict_units,
        )
        log = io.StringIO()
        try:
            with contextlib.redirect_stdout(log), contextlib.redirect_stderr(log):
                ok = mavgen.mavgen(opts, [str(xml_copy)])
        except SystemExit as exc:  # mavgen exits on schema violations
            raise DialectGenerationError(f"mavgen rejected {xml}: {exc}\n{log.getvalue()}") from None
        except Exception as exc:
            raise DialectGenerationError(f"mavgen failed on {xml}: {exc}\n{log.getvalue()}") from exc
        if not ok or not out_tmp.is_file():
            raise DialectGenerationError(f"mavgen failed on {xml}:\n{log.getvalue()}")
        output.parent.mkdir(parents=True, exist_ok=True)
        _atomic_copy(out_tmp, output)
    return output


def strict_unit_violations(xml: str | Path = XML_PATH) -> list[tuple[int, str, str]]:
    """Validate ``xml`` against pymavlink's unmodified schema, as ``mavgen --strict-units``
    does, and return one ``(line, field name, message)`` per violation (empty: it passes).

    Only the XML itself is checked, not its includes (``common.xml`` passes on its own).
    """
    from lxml import etree
    from pymavlink.generator import mavgen

    schema = etree.XMLSchema(etree.parse(mavgen.schemaFile))
    doc = etree.parse(str(xml))
    if schema.validate(doc):
        return []
    out = []
    for err in schema.error_log:
        elem = next((e for e in doc.iter() if e.sourceline == err.line and e.get("name")), None)
        out.append((err.line, elem.get("name") if elem is not None else "", err.message))
    return out


def regenerate() -> Path:
    """Rewrite the committed ``generated/dsam.py`` from ``dsam.xml``."""
    return generate(GENERATED_PATH)


def _atomic_copy(src: Path, dst: Path) -> None:
    fd, tmp = tempfile.mkstemp(prefix=f".{dst.name}.", dir=dst.parent)
    os.close(fd)
    try:
        shutil.copyfile(src, tmp)
        os.chmod(tmp, 0o644)
        os.replace(tmp, dst)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def install_dialect(target_dir: str | Path | None = None) -> list[Path]:
    """Copy ``generated/dsam.py`` and ``dsam.xml`` into pymavlink's ``dialects/v20`` directory
    (or ``target_dir``) so that ``mavlogdump.py --dialect dsam`` and
    ``mavutil.set_dialect("dsam")`` find them. Returns the written paths; files that are
    already identical are left alone. Raises ``PermissionError`` with the directory named if
    it is not writable.
    """
    target = Path(target_dir) if target_dir is not None else _pymavlink_v20_dir()
    if not os.access(target, os.W_OK):
        raise PermissionError(f"{target}: not writable; cannot install the {DIALECT_NAME} dialect there")
    written = []
    for src, name in ((GENERATED_PATH, f"{DIALECT_NAME}.py"), (XML_PATH, f"{DIALECT_NAME}.xml")):
        dst = target / name
        if dst.is_file() and dst.read_bytes() == src.read_bytes():
            continue
        _atomic_copy(src, dst)
        written.append(dst)
    return written


def dialect_installed(target_dir: str | Path | None = None) -> bool:
    """True if pymavlink's ``dialects/v20`` holds exactly the committed module and XML."""
    target = Path(target_dir) if target_dir is not None else _pymavlink_v20_dir()
    for src, name in ((GENERATED_PATH, f"{DIALECT_NAME}.py"), (XML_PATH, f"{DIALECT_NAME}.xml")):
        dst = target / name
        if not dst.is_file() or dst.read_bytes() != src.read_bytes():
            return False
    return True
