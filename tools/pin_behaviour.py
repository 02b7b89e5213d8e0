"""Pin the controllers' behaviour: the disturbed eight (``params/experiments/eight_disturbed``,
truth-state feedback) flown in process by every scheme, its metrics and a SHA-256 of every
channel of its flight record.

    python tools/pin_behaviour.py            # compare with tests/data/pinned_eight_disturbed.json
    python tools/pin_behaviour.py --write    # write it (only when a change is meant to alter
                                             # the behaviour, e.g. the plant's physics)

``tests/test_pinned_behaviour.py`` asserts equality bit for bit: a restructuring that keeps every
arithmetic operation keeps every bit; one that reorders a sum shows up here first.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
import warnings
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
PIN_FILE = ROOT / "tests" / "data" / "pinned_eight_disturbed.json"
EXPERIMENT = "eight_disturbed"
UNPINNED = ("wall_time_s",)  # the machine's speed, not the behaviour


def record_sha256(record) -> str:
    """SHA-256 over every channel of a flight record (name, dtype, shape, bytes), in name order."""
    h = hashlib.sha256()
    for name in sorted(record.keys()):
        a = np.ascontiguousarray(record[name])
        h.update(f"{name}|{a.dtype.str}|{a.shape}".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def fly_all() -> dict[str, dict]:
    """{scheme: {"metrics": ..., "record_sha256": ...}} for every scheme of the experiment."""
    if str(ROOT) not in sys.path:
        sys.path.insert(0, str(ROOT))
    from dsam_companion.config.core import ParameterWarning
    from dsam_companion.config.experiment import SCHEMES, load_experiment
    from experiments.runner import run_experiment

    out = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ParameterWarning)
        for scheme in SCHEMES:
            res = run_experiment(load_experiment(EXPERIMENT), scheme, plots=False)
            metrics = {k: v for k, v in res.metrics.items() if k not in UNPINNED}
            out[scheme] = {"metrics": metrics, "record_sha256": record_sha256(res.record)}
    return out


def _same(a, b) -> bool:
    """Equal, or both NaN (an undefined metric, e.g. a force in free flight)."""
    if isinstance(a, float) and isinstance(b, float) and a != a and b != b:
        return True
    return a == b


def differences(pinned: dict, now: dict) -> list[str]:
    """What differs, one line each (empty: identical)."""
    out = []
    for scheme in sorted(set(pinned) | set(now)):
        a, b = pinned.get(scheme), now.get(scheme)
        if a is None or b is None:
            out.append(f"{scheme}: {'not pinned' if a is None else 'not flown'}")
            continue
        for key in sorted(set(a["metrics"]) | set(b["metrics"])):
            va, vb = a["metrics"].get(key), b["metrics"].get(key)
            if not _same(va, vb):
                out.append(f"{scheme}: {key} pinned {va!r}, now {vb!r}")
        if a["record_sha256"] != b["record_sha256"]:
            out.append(f"{scheme}: flight record differs (sha256 {b['record_sha256'][:12]}...)")
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--write", action="store_true", help=f"write {PIN_FILE.relative_to(ROOT)}")
    args = ap.parse_args(argv)
    now = fly_all()
    if args.write:
        PIN_FILE.parent.mkdir(parents=True, exist_ok=True)
        PIN_FILE.write_text(json.dumps(now, indent=1, sort_keys=True) + "\n")
        print(f"wrote {PIN_FILE.relative_to(ROOT)}")
        return 0
    diff = differences(json.loads(PIN_FILE.read_text()), now)
    print("\n".join(diff) if diff else "identical to the pin")
    return 1 if diff else 0


if __name__ == "__main__":
    sys.exit(main())
