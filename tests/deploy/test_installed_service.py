"""The service as a lab installs it: the wheel built from this checkout, installed in a fresh
venv outside it (no extras: what the Pi needs), the unit file checked by systemd's own tool, and
the unit's ``ExecStart`` (paths substituted) flying a short SITL campaign from ``/`` as an
unprivileged user, with systemd's notify socket and watchdog played by this test.

Slow (a wheel build and a venv install, then the flight): one to four minutes, by the state of the pip cache.
"""

from __future__ import annotations

import contextlib
import os
import pwd
import shlex
import shutil
import socket
import stat
import subprocess
import sys
import tempfile
import threading
from pathlib import Path

import pytest

from dsam_companion.config.search import params_dir
from experiments.loopback import run_loopback

# real-time flights share one test worker (pyproject: --dist loadgroup): on a 2-core machine two
# of them at once, beside the other worker's tests, starve each other's control loops
pytestmark = pytest.mark.xdist_group("realtime")


ROOT = Path(__file__).resolve().parents[2]
UNIT = ROOT / "deploy" / "dsam-companion@.service"
VENV_IN_UNIT = "/opt/dsam-companion/venv"
CAMPAIGN = "sitl_eight_short"


def _unit_service() -> dict[str, list[str]]:
    out: dict[str, list[str]] = {}
    section = None
    for raw in UNIT.read_text().splitlines():
        line = raw.strip()
        if line.startswith("[") and line.endswith("]"):
            section = line[1:-1]
        elif line and not line.startswith("#") and section == "Service":
            key, _, value = line.partition("=")
            out.setdefault(key, []).append(value)
    return out


def _runnable_by_all(path: Path) -> bool:
    """Every directory on the way to ``path`` searchable and the file executable by others."""
    p = path.resolve()
    if not p.stat().st_mode & stat.S_IXOTH:
        return False
    return all(d.stat().st_mode & stat.S_IXOTH for d in p.parents)


def _unprivileged() -> tuple[str | None, Path]:
    """(user to run the service as, a Python that user can run): ``nobody`` when this test runs
    as root, else the current (already unprivileged) user."""
    if os.geteuid() != 0:
        return None, Path(sys.executable)
    user = "nobody"
    pwd.getpwnam(user)
    ver = f"python{sys.version_info.major}.{sys.version_info.minor}"
    for cand in (Path(sys.executable), Path("/usr/bin") / ver, Path("/usr/local/bin") / ver):
        if cand.exists() and _runnable_by_all(cand):
            return user, cand
    raise AssertionError(f"no {ver} that user {user!r} may run (the venv needs one)")


@pytest.fixture(scope="module")
def installed():
    user, python = _unprivileged()
    base = Path(tempfile.mkdtemp(prefix="dsam-installed-", dir="/tmp"))
    base.chmod(0o755)
    wheels = base / "wheel"
    # from a clean copy of the sources: a build/ left in the checkout by an earlier build would
    # put files into the wheel that the sources no longer have
    src = base / "src"
    shutil.copytree(
        ROOT,
        src,
        ignore=shutil.ignore_patterns(
            ".git", ".venv", "build", "dist", "*.egg-info", "runs", "__pycache__", ".*_cache"
        ),
    )
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(wheels), str(src)], check=True
    )
    (wheel,) = wheels.glob("dsam_companion-*.whl")
    venv = base / "venv"
    subprocess.run([str(python), "-m", "venv", str(venv)], check=True)
    subprocess.run([str(venv / "bin" / "pip"), "install", "-q", str(wheel)], check=True)
    # the compiled steps: the first start compiles them (minutes on a busy 2-core machine) before
    # it answers; built here, as the service user, into the cache the unit's environment names
    cache = base / "cache"
    cache.mkdir()
    if user is not None:
        os.chown(cache, pwd.getpwnam(user).pw_uid, pwd.getpwnam(user).pw_gid)
    warm = (
        "from dsam_companion.config.campaign import load_campaign as L; "
        f"from dsam_companion.runtime.companion import build_core as B; B(L({CAMPAIGN!r}))"
    )
    subprocess.run(
        [str(venv / "bin" / "python"), "-W", "ignore", "-c", warm],
        cwd="/", env={"PATH": "/usr/bin:/bin", "DSAM_CACHE_DIR": str(cache)}, check=True, **_as_user(user),
    )  # fmt: skip
    yield {"base": base, "venv": venv, "user": user, "cache": cache}
    shutil.rmtree(base, ignore_errors=True)


def _as_user(user: str | None) -> dict:
    return {} if user is None else {"user": user, "group": pwd.getpwnam(user).pw_gid}


@pytest.mark.parametrize(
    ("unit_file", "instance"),
    [(UNIT, CAMPAIGN), (ROOT / "deploy" / "dsam-mocap-bridge@.service", "vicon")],
    ids=["companion", "mocap-bridge"],
)
def test_systemd_verifies_the_unit(installed, unit_file, instance):
    tool = shutil.which("systemd-analyze")
    if tool is None:
        pytest.skip("systemd-analyze is not on this machine: the unit files are not verified here")
    d = installed["base"] / "units"
    d.mkdir(exist_ok=True)
    text = unit_file.read_text().replace(VENV_IN_UNIT, str(installed["venv"]))
    unit = d / unit_file.name.replace("@.", f"@{instance}.")
    unit.write_text(text)
    res = subprocess.run([tool, "verify", str(unit)], capture_output=True, text=True)
    assert res.returncode == 0, res.stdout + res.stderr
    # and the tool does fail on a unit whose ExecStart is not there (the check is real)
    unit.write_text(unit_file.read_text())
    assert subprocess.run([tool, "verify", str(unit)], capture_output=True).returncode != 0


def test_the_installed_package_lists_every_experiment_from_root(installed):
    res = subprocess.run(
        [str(installed["venv"] / "bin" / "dsam-sim"), "list"],
        cwd="/", capture_output=True, text=True, **_as_user(installed["user"]),
    )  # fmt: skip
    assert res.returncode == 0, res.stderr
    names = {line.split()[0] for line in res.stdout.splitlines() if line.strip()}
    assert names == {p.stem for p in (params_dir() / "experiments").glob("*.toml")}
    assert "INVALID" not in res.stdout


@contextlib.contextmanager
def unit_limits(svc: dict[str, list[str]]):
    """The resource limits the unit gives the service (LimitRTPRIO, LimitNICE, LimitMEMLOCK), as
    systemd sets them before it starts ExecStart: in this process while the service is started
    (the child inherits them), where this process may raise them (root); else as they are."""
    import resource

    want = {}
    if "LimitRTPRIO" in svc:
        want[resource.RLIMIT_RTPRIO] = int(svc["LimitRTPRIO"][0])
    if "LimitNICE" in svc:  # a nice value n is the rlimit 20 - n
        want[resource.RLIMIT_NICE] = 20 - int(svc["LimitNICE"][0])
    if "LimitMEMLOCK" in svc:
        v = svc["LimitMEMLOCK"][0]
        want[resource.RLIMIT_MEMLOCK] = resource.RLIM_INFINITY if v == "infinity" else int(v)
    old = {r: resource.getrlimit(r) for r in want}
    try:
        for r, v in want.items():
            try:
                resource.setrlimit(r, (v, v))
            except (ValueError, OSError):  # no CAP_SYS_RESOURCE (a container): as far as allowed
                hard = old[r][1]
                inf = resource.RLIM_INFINITY
                soft = v if hard == inf else hard if v == inf else min(v, hard)
                resource.setrlimit(r, (soft, hard))
        yield
    finally:
        for r, v in old.items():
            resource.setrlimit(r, v)


class NotifySocket:
    """systemd's side of sd_notify: a datagram socket that records every message."""

    def __init__(self, path: Path):
        self.path = path
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(str(path))
        path.chmod(0o777)
        self.sock.settimeout(0.2)
        self.messages: list[str] = []
        self._stop = False
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        while not self._stop:
            try:
                data = self.sock.recv(4096)
            except TimeoutError:
                continue
            except OSError:
                return
            self.messages.extend(data.decode(errors="replace").splitlines())

    def close(self) -> None:
        self._stop = True
        self.thread.join(timeout=2)
        self.sock.close()


def _texts_in_tlog(run_dirs: list[Path], severity: int | None = None) -> list[str]:
    """The companion's STATUSTEXTs (of ``severity``; None: all) in its tlogs, chunked texts
    reassembled."""
    from dsam_companion.io.log import iter_tlog
    from dsam_companion.io.mavlink import dialect

    texts: dict[tuple, str] = {}
    seen: set[tuple] = set()  # each text goes to both links: the tlog holds it twice
    for d in run_dirs:
        if not (d / "flight.tlog").exists():
            continue
        mav = dialect.MAVLink(None)
        mav.robust_parsing = True
        for _, frame in iter_tlog(d / "flight.tlog"):
            for m in mav.parse_buffer(frame) or []:
                if m.get_type() != "STATUSTEXT" or (severity is not None and m.severity != severity):
                    continue
                t = (m.text if isinstance(m.text, str) else m.text.decode(errors="replace")).rstrip("\x00")
                key = (d, m.get_srcSystem(), m.id or ("single", t))
                if (key, m.chunk_seq) in seen:
                    continue
                seen.add((key, m.chunk_seq))
                texts[key] = texts.get(key, "") + t
    return list(texts.values())


def _degraded(user: str | None) -> list[str]:
    """The warnings the unit's real-time options must give here, outside systemd, as ``user``."""
    import resource

    out = []
    if 3 not in os.sched_getaffinity(0):  # --cpu 3: the Pi 5's last core
        out.append("not pinned to CPU [3]")
    dev = Path("/dev/cpu_dma_latency")  # --cpu-latency-us 0 (the unit's udev rule grants it)
    if (
        not dev.exists()
        or (user is not None and not dev.stat().st_mode & stat.S_IWOTH)
        or (user is None and not os.access(dev, os.W_OK))
    ):
        out.append("CPU wake-up latency not limited")
    if resource.getrlimit(resource.RLIMIT_RTPRIO)[0] < 50 and (user is not None or os.geteuid() != 0):
        out.append("no real-time priority")  # --rt-priority 50 beyond LimitRTPRIO
    return out


def test_the_units_execstart_flies_a_campaign_as_an_unprivileged_user(installed):
    svc = _unit_service()
    base, user = installed["base"], installed["user"]
    log_root, cache = base / "log", installed["cache"]
    log_root.mkdir()
    if user is not None:
        os.chown(log_root, pwd.getpwnam(user).pw_uid, pwd.getpwnam(user).pw_gid)
    notify = NotifySocket(base / "notify.sock")
    env = {"PATH": "/usr/bin:/bin", "NOTIFY_SOCKET": str(notify.path)}
    env["WATCHDOG_USEC"] = str(int(float(svc["WatchdogSec"][0].rstrip("s")) * 1e6))
    for assignment in svc.get("Environment", []):
        key, _, value = assignment.partition("=")
        env[key] = str(cache) if key == "DSAM_CACHE_DIR" else value

    def companion(campaign_file: str) -> dict:
        argv = shlex.split(svc["ExecStart"][0].replace(VENV_IN_UNIT, str(installed["venv"])))
        argv = [
            campaign_file if a == "/etc/dsam-companion/%i.toml" else str(log_root) if a.endswith("/%i") else a
            for a in argv
        ]
        assert "%i" not in " ".join(argv), argv
        # + --lockstep: an unprivileged service outside systemd gets no real-time priority here,
        # and on a test machine shared with other tests a real-time flight would fly the load
        # (late ticks, then the deadline landing, or worse); the SITL's lockstep clock makes the
        # flight independent of it. Everything else is the unit's command line as it stands.
        return {"args": [*argv, "--lockstep"], "env": env, "cwd": "/", **_as_user(user)}

    out = base / "flight"
    out.mkdir()
    out.chmod(0o755)
    try:
        with unit_limits(svc):
            expected = _degraded(user)
            code = run_loopback(
                out_dir=str(out), campaign=CAMPAIGN, clock="lockstep", isolated=True, companion=companion,
                evaluate=False,
            )  # fmt: skip
    finally:
        notify.close()
    runs = sorted(p for p in log_root.iterdir() if p.is_dir())
    assert runs, "no run directory under the log root"
    assert code == 0, "the installed service did not fly the campaign to the disarm:\n" + "\n".join(
        _texts_in_tlog(runs)
    )
    assert "READY=1" in notify.messages
    assert notify.messages.count("WATCHDOG=1") >= 5, notify.messages[:20]
    # what the unit asks and an unprivileged user outside systemd may not have: one warning each
    # (in the first run directory: a new one starts at the arming)
    from dsam_companion.io.mavlink import dialect

    warnings = _texts_in_tlog(runs, dialect.MAV_SEVERITY_WARNING)
    assert expected, "nothing to degrade on this machine: the check would be empty"
    for needle in expected:
        hits = [w for w in warnings if needle in w]
        assert len(hits) == 1, (needle, warnings)
