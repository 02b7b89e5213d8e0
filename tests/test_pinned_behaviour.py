"""The controllers fly the disturbed eight bit for bit as pinned (``tools/pin_behaviour.py``):
restructuring the code must not change one operation of what the schemes compute. A change
meant to alter the behaviour re-pins with ``python tools/pin_behaviour.py --write`` and says so
in its commit."""

from __future__ import annotations

import importlib.util
import json
import math
import sys
from pathlib import Path

_PATH = Path(__file__).resolve().parents[1] / "tools" / "pin_behaviour.py"
_spec = importlib.util.spec_from_file_location("pin_behaviour", _PATH)
pin = importlib.util.module_from_spec(_spec)
sys.modules.setdefault("pin_behaviour", pin)
_spec.loader.exec_module(pin)


def test_disturbed_eight_is_bit_identical_to_the_pin():
    pinned = json.loads(pin.PIN_FILE.read_text())
    assert set(pinned) == {"nmpc-ff", "nmpc-ff-indi", "nmpc-ff-cindi"}
    now = pin.fly_all()
    assert not pin.differences(pinned, now), "\n".join(pin.differences(pinned, now))


def test_the_comparison_sees_one_bit_and_takes_nan_as_nan():
    def entry(rmse, sha="x"):
        return {
            "s": {"metrics": {"ee_pos_rmse_m": rmse, "force_normal_mean_n": math.nan}, "record_sha256": sha}
        }

    assert pin.differences(entry(0.1), entry(0.1)) == []
    one_ulp = pin.differences(entry(0.1), entry(math.nextafter(0.1, 1.0)))
    assert len(one_ulp) == 1 and "ee_pos_rmse_m" in one_ulp[0]
    assert len(pin.differences(entry(0.1), entry(0.1, "y"))) == 1
