"""The C++ floor: ``bench/cpp/law.cpp`` built on demand against the Pinocchio of the ``pin`` wheel.

The binary is cached in ``bench/_build/`` (override with ``IMPEDANCE_BENCH_BUILD_DIR``), keyed by a
hash of the source, the flags and the Pinocchio version, so it is compiled once (about a minute on
two cores). The model is handed over with ``pin.Model.saveToBinary`` because the wheel ships no
URDF-parser headers.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np
import pinocchio as pin

from bench.common import WARMUP_S, InputSequence, LawParams, Skipped

SOURCE = Path(__file__).with_name("cpp") / "law.cpp"
DEFINES = [
    "-DBOOST_MPL_LIMIT_LIST_SIZE=30",
    "-DBOOST_MPL_LIMIT_VECTOR_SIZE=30",
    "-DBOOST_MPL_CFG_NO_PREPROCESSED_HEADERS",
    "-DBOOST_FUSION_INVOKE_MAX_ARITY=12",
    "-DNDEBUG",
]
LIBS = ["-lpinocchio_default", "-lboost_serialization", "-lboost_filesystem"]


def cmeel_prefix() -> Path:
    """The ``cmeel.prefix`` directory holding Pinocchio's headers and libraries.

    Returns:
        The prefix (``.../site-packages/cmeel.prefix``).
    """
    p = Path(pin.__file__).resolve()
    for parent in p.parents:
        if parent.name == "cmeel.prefix":
            return parent
    import sysconfig

    return Path(sysconfig.get_paths()["purelib"]) / "cmeel.prefix"


def build_dir() -> Path:
    """Cache directory for the compiled binary."""
    env = os.environ.get("IMPEDANCE_BENCH_BUILD_DIR")
    return Path(env) if env else Path(__file__).with_name("_build")


def _compile_command(prefix: Path, out: Path) -> list[str]:
    cxx = shutil.which("g++") or shutil.which("c++") or "g++"
    return [
        cxx, "-O3", "-std=c++17", *DEFINES,
        f"-I{prefix / 'include'}", f"-I{prefix / 'include' / 'eigen3'}",
        str(SOURCE), "-o", str(out),
        f"-L{prefix / 'lib'}", *LIBS, f"-Wl,-rpath,{prefix / 'lib'}",
    ]


def binary_path() -> Path:
    """Where the binary for the current source, flags and Pinocchio version lives."""
    prefix = cmeel_prefix()
    key = hashlib.sha256()
    key.update(SOURCE.read_bytes())
    key.update(" ".join(_compile_command(prefix, Path("x"))).encode())
    key.update(pin.__version__.encode())
    return build_dir() / f"law-{key.hexdigest()[:16]}"


def availability() -> Skipped | None:
    """Check that a compiler and the headers are present.

    Returns:
        None when the floor can be built, else a :class:`Skipped` with the reason and the fix.
    """
    if not (shutil.which("g++") or shutil.which("c++")):
        return Skipped("no C++ compiler (g++) on PATH: apt-get install g++")
    prefix = cmeel_prefix()
    if not (prefix / "include" / "pinocchio" / "multibody.hpp").exists():
        return Skipped(f"Pinocchio headers not found under {prefix}/include (pip install pin)")
    if not (prefix / "include" / "eigen3" / "Eigen" / "Dense").exists():
        return Skipped(f"Eigen headers not found under {prefix}/include/eigen3: pip install cmeel-eigen")
    if not (prefix / "lib" / "libpinocchio_default.so").exists():
        return Skipped(f"libpinocchio_default.so not found under {prefix}/lib")
    return None


def ensure_built(allow_build: bool = True) -> Path | Skipped:
    """Return the cached binary, building it when needed and allowed.

    Args:
        allow_build: When False (``--quick``), a binary that is not cached yet is reported as
            skipped rather than compiled (compiling takes about a minute).

    Returns:
        The binary path, or a :class:`Skipped`.
    """
    missing = availability()
    if missing is not None:
        return missing
    exe = binary_path()
    if exe.exists():
        return exe
    if not allow_build:
        return Skipped(
            "C++ floor not built yet (about 1 min with g++ -O3); run `impedance bench latency` "
            "once without --quick to build and cache it in " + str(exe.parent)
        )
    exe.parent.mkdir(parents=True, exist_ok=True)
    tmp = exe.with_suffix(".tmp")
    proc = subprocess.run(_compile_command(cmeel_prefix(), tmp), capture_output=True, text=True)
    if proc.returncode != 0:
        return Skipped("g++ failed: " + proc.stderr.strip()[-2000:])
    tmp.replace(exe)
    return exe


def _fmt(x: np.ndarray) -> str:
    # C++ streams do not parse "inf": an unbounded integral clamp becomes 1e300.
    return " ".join(repr(float(v)) if np.isfinite(v) else "1e300" for v in np.ravel(x))


def write_config(
    path: Path, model_path: Path, model: pin.Model, p: LawParams, inputs: InputSequence
) -> None:
    """Write the whitespace-separated config read by ``law.cpp``.

    Args:
        path: Config file to write.
        model_path: Binary model file (from ``saveToBinary``).
        model: The model (for nq, nv).
        p: Law parameters.
        inputs: Input sequence.
    """
    lines = [
        str(model_path),
        f"{model.nq} {model.nv} {p.m} {int(p.pose)}",
        " ".join(str(int(r)) for r in p.rows),
        f"{p.frame_id} {p.sensor_frame_id}",
        f"{p.dt!r} {p.acc_cutoff_hz!r} {p.max_dt!r}",
        _fmt(p.inertia), _fmt(p.damping), _fmt(p.stiffness),
        _fmt(p.kp), _fmt(p.kv), _fmt(p.ki), _fmt(p.integral_clamp), _fmt(p.tau_limit),
        str(len(inputs)),
    ]
    for k in range(len(inputs)):
        lines.append(f"{_fmt(inputs.q[k])} {_fmt(inputs.v[k])} {_fmt(inputs.wrench[k])}")
    path.write_text("\n".join(lines) + "\n")


class Prepared:
    """The model binary and the config of one (model, parameters, inputs), written once.

    The files are written to a temporary directory on the first :meth:`run` and reused by every
    later one (the binary reads them afresh on each run); leaving the ``with`` block, or
    :meth:`close`, removes them.

    Args:
        model: Model to hand over.
        p: Law parameters.
        inputs: Input sequence.
    """

    def __init__(self, model: pin.Model, p: LawParams, inputs: InputSequence) -> None:
        self.model, self.p, self.inputs = model, p, inputs
        self._dir: tempfile.TemporaryDirectory[str] | None = None
        self._config: Path | None = None

    def __enter__(self) -> Prepared:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Remove the files (if written)."""
        if self._dir is not None:
            self._dir.cleanup()
            self._dir = self._config = None

    def config(self) -> Path:
        """The config file, written (with the model binary) on the first call."""
        if self._config is None:
            self._dir = tempfile.TemporaryDirectory(prefix="impedance-bench-")
            mpath = Path(self._dir.name) / "model.bin"
            cpath = Path(self._dir.name) / "config.txt"
            self.model.saveToBinary(str(mpath))
            write_config(cpath, mpath, self.model, self.p, self.inputs)
            self._config = cpath
        return self._config

    def run(self, exe: Path, mode: str, warmup: int = 1000, cycles: int = 10000,
            warmup_s: float = WARMUP_S) -> dict:
        """Run the binary on these files; arguments and result as :func:`run`."""
        args = [str(exe), str(self.config()), mode]
        if mode == "time":
            args += [str(warmup), str(cycles), str(round(warmup_s * 1e9))]
        proc = subprocess.run(args, capture_output=True, text=True)
        if proc.returncode != 0:
            raise RuntimeError(f"{exe.name} failed ({proc.returncode}): {proc.stderr.strip()}")
        out = json.loads(proc.stdout)
        if "tau" in out:
            out["tau"] = np.asarray(out["tau"], dtype=float)
        if "ns" in out:
            out["ns"] = np.asarray(out["ns"], dtype=np.int64)
        return out


def run(
    exe: Path,
    model: pin.Model,
    p: LawParams,
    inputs: InputSequence,
    mode: str,
    warmup: int = 1000,
    cycles: int = 10000,
) -> dict:
    """Run the binary once (files written for this run only; see :class:`Prepared` to reuse them).

    Args:
        exe: The built binary.
        model: Model to hand over.
        p: Law parameters.
        inputs: Input sequence.
        mode: ``"check"`` (tau for every sample, from reset) or ``"time"``.
        warmup: Untimed cycles (time mode).
        cycles: Timed cycles (time mode).

    Returns:
        ``{"tau": (n, nv) array}`` for check, ``{"ns": (cycles,) array}`` for time.

    Raises:
        RuntimeError: When the binary fails.
    """
    with Prepared(model, p, inputs) as prepared:
        return prepared.run(exe, mode, warmup, cycles)
