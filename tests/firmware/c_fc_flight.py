"""A loopback flight with the C flight controller between the companion and the Python plant.

Three processes on free ports: the plant and its mocap publisher (``dsam-sitl --fc external``,
:mod:`sitl.plant_server`), the C reference FC (``fc_host --plant``: MAVLink with the companion,
the raw actuator/sensor protocol with the plant, its own LAND failsafe from ``fc_land.c``), and
the companion (``dsam-companion fly``, real time), with our ground station as the operator.
Used by ``test_c_fc_flight.py``; runs alone too:

    python tests/firmware/c_fc_flight.py OUT_DIR FC_HOST_BINARY
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
if str(ROOT) not in sys.path:  # run as a script
    sys.path.insert(0, str(ROOT))

from dsam_companion.config.campaign import load_campaign  # noqa: E402
from dsam_companion.config.link import load_link  # noqa: E402
from experiments.loopback import Operator, _start_pose, isolated_params  # noqa: E402

CAMPAIGN = "sitl_eight_short"
RT_PRIORITY = 10  # SCHED_FIFO for the three loops where the user may (as tools/failsafe_times.py)


@dataclass
class CFlight:
    """The three processes of one flight (see the module doc); ``start``, drive, ``stop``."""

    out: Path
    fc_host: Path
    max_s: float = 120.0
    campaign_name: str = CAMPAIGN
    procs: dict = field(default_factory=dict)
    fc_summary: dict = field(default_factory=dict)
    comp_stdout: str = ""

    def __post_init__(self) -> None:
        self.out = Path(self.out)
        self.out.mkdir(parents=True, exist_ok=True)
        self.campaign_file, sitl_link, self.mocap_file, self.client = isolated_params(
            self.out, self.campaign_name
        )
        self.campaign = load_campaign(self.campaign_file)
        t = load_link(sitl_link).transport
        self.fc_local, self.fc_remote = t.udp_local, t.udp_remote
        self.plant_port = 0  # the plant binds a free one and says which
        self.sitl_dir, self.comp_dir = self.out / "sitl", self.out / "companion"
        self.op: Operator | None = None

    def start(self) -> None:
        """The companion first (until its ground-station heartbeat: its loop reads the FC link),
        then the plant, then the FC: no backlog of FC frames waits for a companion still
        importing (it would read it as a clock jump)."""
        x, y, z, yaw = _start_pose(self.campaign)
        py, env = sys.executable, dict(os.environ)
        self.procs["comp"] = subprocess.Popen(
            [py, "-m", "dsam_companion.runtime.cli", "fly", "--campaign", self.campaign_file,
             "--log-dir", str(self.comp_dir), "--max-duration", str(self.max_s), "--idle-exit", "60",
             "--rt-priority", str(RT_PRIORITY)],
            env=env, cwd=ROOT, stdout=subprocess.PIPE, text=True,
        )  # fmt: skip
        self.op = Operator(self.client)
        if not self.op.pump(120.0, lambda: self.op.heartbeats > 0, self.alive):
            raise RuntimeError("no heartbeat from the companion")
        self.procs["plant"] = subprocess.Popen(
            [py, "-m", "sitl.cli", "--fc", "external", "--plant-port", str(self.plant_port),
             "--vehicle", self.campaign.vehicle, "--mocap", self.mocap_file, f"--start={x},{y},{z},{yaw}",
             "--log-dir", str(self.sitl_dir), "--quiet", "--duration", str(self.max_s),
             "--rt-priority", str(RT_PRIORITY)],
            env=env, cwd=ROOT, stdout=subprocess.PIPE, text=True,
        )  # fmt: skip
        ready = json.loads(self.procs["plant"].stdout.readline())
        assert ready["ready"], ready
        self.plant_port = ready["plant_port"]
        self.procs["fc"] = subprocess.Popen(
            [str(self.fc_host), "--plant", f"127.0.0.1:{self.plant_port}", "--local", self.fc_local,
             "--remote", self.fc_remote, "--duration-s", str(self.max_s), "--rt-priority", str(RT_PRIORITY)],
            stdout=subprocess.PIPE, text=True,
        )  # fmt: skip
        assert json.loads(self.procs["fc"].stdout.readline()) == {"ready": True}

    def alive(self) -> bool:
        return all(p.poll() is None for p in self.procs.values())

    def kill_companion(self) -> float:
        """SIGKILL the companion (in flight: the FC's command timeout must take over)."""
        t = time.time()
        self.procs["comp"].send_signal(signal.SIGKILL)
        self.procs["comp"].wait(timeout=10)
        return t

    def stop(self) -> None:
        comp = self.procs.get("comp")
        if comp is not None:
            try:
                self.comp_stdout, _ = comp.communicate(timeout=30)
            except subprocess.TimeoutExpired:
                comp.send_signal(signal.SIGINT)
                self.comp_stdout, _ = comp.communicate(timeout=10)
            self.comp_stdout = self.comp_stdout or ""
        for name in ("fc", "plant"):
            p = self.procs.get(name)
            if p is not None and p.poll() is None:
                p.send_signal(signal.SIGINT)
        fc = self.procs.get("fc")
        if fc is not None:
            text, _ = fc.communicate(timeout=20)
            lines = [ln for ln in (text or "").splitlines() if ln.startswith("{")]
            self.fc_summary = json.loads(lines[-1]) if lines else {}
        plant = self.procs.get("plant")
        if plant is not None:
            try:
                plant.wait(timeout=20)
            except subprocess.TimeoutExpired:
                plant.kill()
                plant.wait(timeout=10)
        if self.op is not None:
            self.op.close()

    def plant_summary(self) -> dict:
        return json.loads((self.sitl_dir / "summary.json").read_text())


if __name__ == "__main__":
    from experiments.loopback import _parse_timing, fly_mission, write_results

    f = CFlight(Path(sys.argv[1]), Path(sys.argv[2]))
    t0 = time.monotonic()
    f.start()
    try:
        code = fly_mission(f.op, f.campaign, f.alive, lambda: f.procs["comp"].poll() is not None)
    finally:
        f.stop()
    print("texts", f.op.texts)
    print("mission", code, "fc", f.fc_summary, "plant", f.plant_summary(), "comp", f.comp_stdout)
    m = write_results(f.out, f.campaign, _parse_timing(f.comp_stdout), time.monotonic() - t0)
    print(json.dumps(m, indent=1))
