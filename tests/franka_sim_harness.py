"""franka-sim for the tests: its own cached venv, an offline MJCF, one server per host.

franka-sim (a MuJoCo server speaking libfranka's network protocol) pins ``numpy==1.26.4`` and
``mujoco<3.3``, which cannot share an environment with pin 4 (numpy >= 2); so it gets its own
virtual environment, built once from the package registry and cached under
``~/.cache/impedance-pid/franka-sim-venv-<version>-py<X.Y>`` (``$IMPEDANCE_CACHE`` moves the
cache). Offline it cannot fetch its MuJoCo Menagerie model; :func:`write_mjcf` compiles its
bundled ``models/fr3.urdf`` with MuJoCo (meshes stripped: they are not shipped) and gives every
joint an armature (0.2 kg·m²), without which its idle position servo is unstable. The server
listens on the fixed port 1337, so every test that uses it takes an exclusive ``flock`` on
``<cache>/franka-sim.lock`` for as long as its server lives, and the server is ended by its
process id.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

FRANKA_SIM_VERSION = "1.1.7"
PORT = 1337
ARMATURE = 0.2  # [kg·m²] on every joint of the generated MJCF
CACHE = Path(os.environ.get("IMPEDANCE_CACHE", Path.home() / ".cache" / "impedance-pid"))

_MJCF_SCRIPT = r"""
import sys, xml.etree.ElementTree as ET
from pathlib import Path
import mujoco, franka_sim
urdf = Path(franka_sim.__file__).parent / "models" / "fr3.urdf"
root = ET.parse(urdf).getroot()
for link in root.iter("link"):
    for tag in ("visual", "collision"):
        for el in link.findall(tag):
            link.remove(el)
m = mujoco.MjModel.from_xml_string(ET.tostring(root, encoding="unicode"))
out = Path(sys.argv[1])
mujoco.mj_saveLastXML(str(out), m)
tree = ET.parse(out)
for j in tree.getroot().iter("joint"):
    j.set("armature", sys.argv[2])
tree.write(out)
print(out)
"""


def venv_dir() -> Path:
    """The cached venv's directory, keyed by franka-sim's and this Python's versions."""
    return CACHE / f"franka-sim-venv-{FRANKA_SIM_VERSION}-py{sys.version_info[0]}.{sys.version_info[1]}"


def ensure_venv() -> tuple[Path, float]:
    """Build the venv if it is missing (under the lock: one builder at a time).

    Returns:
        The venv's python and the seconds spent building it (0 if it was cached).
    """
    d = venv_dir()
    py = d / "bin" / "python"
    stamp = d / ".complete"
    if stamp.exists():
        return py, 0.0
    CACHE.mkdir(parents=True, exist_ok=True)
    t0 = time.monotonic()
    with _flock(CACHE / "franka-sim-venv.lock"):
        if not stamp.exists():
            subprocess.run([sys.executable, "-m", "venv", "--clear", str(d)], check=True)
            subprocess.run([str(py), "-m", "pip", "install", "-q", "--disable-pip-version-check",
                            f"franka-sim=={FRANKA_SIM_VERSION}"], check=True)
            stamp.write_text(FRANKA_SIM_VERSION + "\n")
    return py, time.monotonic() - t0


def write_mjcf(py: Path, armature: float = ARMATURE) -> Path:
    """Compile franka-sim's bundled FR3 URDF into an offline MJCF (cached); return its path."""
    out = venv_dir() / f"fr3_armature{armature:g}.xml"
    if not out.exists():
        tmp = out.with_suffix(".tmp.xml")
        subprocess.run([str(py), "-I", "-c", _MJCF_SCRIPT, str(tmp), f"{armature:g}"],
                       check=True, capture_output=True, text=True, cwd=venv_dir())
        tmp.replace(out)
    return out


@contextlib.contextmanager
def _flock(path: Path) -> Iterator[None]:
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def _port_open(port: int) -> bool:
    with socket.socket() as s:
        s.settimeout(0.2)
        return s.connect_ex(("127.0.0.1", port)) == 0


@contextlib.contextmanager
def franka_sim_server(timeout_s: float = 60.0, log: Path | None = None) -> Iterator[int]:
    """Start franka-sim on 127.0.0.1:1337 for the duration of the block; yield its pid.

    Holds the host-wide lock while the server lives; ends the server by its pid (SIGINT, then
    SIGKILL after 5 s).

    Raises:
        RuntimeError: If the server does not listen within ``timeout_s`` (its log is quoted).
    """
    py, _ = ensure_venv()
    mjcf = write_mjcf(py)
    log = log or (CACHE / "franka-sim.log")
    with _flock(CACHE / "franka-sim.lock"):
        if _port_open(PORT):
            raise RuntimeError(f"port {PORT} is taken by a server this harness did not start")
        env = dict(os.environ, FR3_MJCF=str(mjcf))
        env.pop("PYTHONPATH", None)
        with open(log, "w") as fh:
            proc = subprocess.Popen([str(py), "-I", "-m", "franka_sim.run_server", "--no-gripper"],
                                    env=env, stdout=fh, stderr=subprocess.STDOUT,
                                    cwd=venv_dir())
        try:
            t_end = time.monotonic() + timeout_s
            while not _port_open(PORT):
                if proc.poll() is not None or time.monotonic() > t_end:
                    raise RuntimeError(f"franka-sim did not start (exit {proc.poll()}):\n"
                                       + log.read_text()[-3000:])
                time.sleep(0.2)
            yield proc.pid
        finally:
            if proc.poll() is None:
                os.kill(proc.pid, signal.SIGINT)
                try:
                    proc.wait(5.0)
                except subprocess.TimeoutExpired:
                    os.kill(proc.pid, signal.SIGKILL)
                    proc.wait()
