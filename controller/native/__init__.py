"""The native cycle of :class:`~controller.law.ImpedanceController`, built on first use.

``impedance_native.cpp`` (shipped beside this file) is compiled with the system C++17 compiler
against the Pinocchio of the ``pin`` wheel (its headers, ``cmeel-eigen``'s Eigen; the algorithms
instantiated here at -O3, the wheel's ``libpinocchio_default`` linked for the rest) and nanobind,
into a cache directory keyed by a hash of the sources (every ``.cpp``/``.hpp`` here), the compile
command, the compiler's version, Pinocchio's, NumPy's and Python's versions:
``$IMPEDANCE_NATIVE_CACHE`` or ``~/.cache/impedance-pid/native-<hash>/``. A file lock there makes
a second process wait for the first one's build instead of compiling the same thing twice.

:func:`load` returns the extension module, or raises :class:`NativeUnavailable` with the reason
(no compiler, missing headers, a failed build). The controller falls back on the Python law and
says why once per reason (:class:`NativeFallbackWarning`).
"""

from __future__ import annotations

import fcntl
import hashlib
import importlib.machinery
import importlib.util
import os
import shutil
import subprocess
import sys
import sysconfig
import tempfile
import types
from pathlib import Path

import pinocchio as pin

SOURCE = Path(__file__).with_name("impedance_native.cpp")
ALLOCATION = Path(__file__).with_name("allocation.cpp")  # proxsuite: its own translation unit
MODULE = "_impedance_native"
DEFINES = [
    "-DBOOST_MPL_LIMIT_LIST_SIZE=30",
    "-DBOOST_MPL_LIMIT_VECTOR_SIZE=30",
    "-DBOOST_MPL_CFG_NO_PREPROCESSED_HEADERS",
    "-DBOOST_FUSION_INVOKE_MAX_ARITY=12",
    "-DNB_DOMAIN=impedance_pid",
    "-DNDEBUG",
]
# No -DPINOCCHIO_ENABLE_TEMPLATE_INSTANTIATION: the algorithms are instantiated here at -O3 (as
# the C++ floor's are), not called in the wheel's precompiled library (on a 6-DOF pose task the
# precompiled path cost 1.5-2 µs more per cycle; the build takes about twice as long).
# -ffp-contract=off: no fused multiply-adds, so the arithmetic rounds as numpy's does.
FLAGS = ["-O3", "-std=c++17", "-fPIC", "-ffp-contract=off", "-fvisibility=hidden"]
LIBS = ["-lpinocchio_default", "-lboost_serialization"]


class NativeUnavailable(RuntimeError):
    """The native cycle cannot be built or loaded here (the message says why)."""


class NativeFallbackWarning(UserWarning):
    """A controller asked for the native cycle runs the Python law (the message says why)."""


_module: types.ModuleType | None = None
_failure: str | None = None


def sources() -> list[Path]:
    """Every C++ source and header the module is built from (all of them key the cache)."""
    return sorted(p for p in SOURCE.parent.iterdir() if p.suffix in (".cpp", ".hpp", ".h"))


def _prefix() -> Path:
    for parent in Path(pin.__file__).resolve().parents:
        if parent.name == "cmeel.prefix":
            return parent
    return Path(sysconfig.get_paths()["purelib"]) / "cmeel.prefix"


def _compiler() -> str | None:
    return os.environ.get("CXX") or shutil.which("g++") or shutil.which("c++")


def _commands(cxx: str, work: Path, out: Path) -> list[list[str]]:
    """The compile commands (module, nanobind's runtime) and the link command."""
    import nanobind
    import numpy

    prefix = _prefix()
    nb_dir = Path(nanobind.__file__).parent
    inc = [
        f"-I{sysconfig.get_paths()['include']}", f"-I{nanobind.include_dir()}",
        f"-I{nb_dir / 'ext' / 'robin_map' / 'include'}",
        f"-I{prefix / 'include'}", f"-I{prefix / 'include' / 'eigen3'}",
        f"-I{numpy.get_include()}",
    ]
    mod_o, alloc_o, nb_o = work / "module.o", work / "allocation.o", work / "nb_combined.o"
    return [
        [cxx, *FLAGS, *DEFINES, *inc, "-c", str(SOURCE), "-o", str(mod_o)],
        [cxx, *FLAGS, "-DNDEBUG", *inc, "-c", str(ALLOCATION), "-o", str(alloc_o)],
        [cxx, "-O2", *FLAGS[1:], "-DNB_DOMAIN=impedance_pid", "-DNDEBUG", *inc, "-c",
         str(Path(nanobind.source_dir()) / "nb_combined.cpp"), "-o", str(nb_o)],
        [cxx, "-shared", str(mod_o), str(alloc_o), str(nb_o), "-o", str(out),
         f"-L{prefix / 'lib'}", *LIBS, f"-Wl,-rpath,{prefix / 'lib'}"],
    ]


def _missing() -> str | None:
    if _compiler() is None:
        return "no C++17 compiler (g++ or c++ on PATH, or $CXX)"
    try:
        import nanobind  # noqa: F401
    except ImportError:
        return "nanobind is not installed (pip install nanobind)"
    prefix = _prefix()
    for path, fix in (
        (prefix / "include" / "pinocchio" / "multibody.hpp", "pip install pin"),
        (prefix / "include" / "eigen3" / "Eigen" / "Dense", "pip install cmeel-eigen"),
        (prefix / "include" / "proxsuite" / "proxqp" / "dense" / "dense.hpp", "pip install proxsuite"),
        (prefix / "lib" / "libpinocchio_default.so", "pip install pin"),
    ):
        if not path.exists():
            return f"{path} not found ({fix})"
    if not Path(sysconfig.get_paths()["include"], "Python.h").exists():
        return "Python.h not found (the Python development headers)"
    return None


def cache_dir() -> Path:
    """The build directory of this source, compiler and Pinocchio version."""
    cxx = _compiler() or "c++"
    try:
        version = subprocess.run([cxx, "--version"], capture_output=True, text=True,
                                 timeout=30).stdout
    except (OSError, subprocess.SubprocessError):
        version = ""
    key = hashlib.sha256()
    for src in sources():
        key.update(src.name.encode())
        key.update(src.read_bytes())
    for cmd in _commands(cxx, Path("w"), Path("o")):
        key.update(" ".join(cmd).encode())
    key.update(version.encode())
    key.update(pin.__version__.encode())
    import numpy

    key.update(numpy.__version__.encode())
    key.update(sys.version.encode())
    root = os.environ.get("IMPEDANCE_NATIVE_CACHE")
    base = Path(root) if root else Path.home() / ".cache" / "impedance-pid"
    return base / f"native-{key.hexdigest()[:16]}"


def _build(target: Path) -> None:
    cxx = _compiler()
    assert cxx is not None
    with tempfile.TemporaryDirectory(prefix="build-", dir=target.parent) as tmp:
        work = Path(tmp)
        tmp_out = work / target.name
        *compiles, link = _commands(cxx, work, tmp_out)
        # The translation units compile side by side (the Pinocchio one takes the longest).
        procs = [subprocess.Popen(c, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
                 for c in compiles]
        errors = []
        for proc in procs:
            out, _ = proc.communicate()
            if proc.returncode != 0:
                errors.append(out.strip()[-3000:])
        if errors:
            raise NativeUnavailable("the native build failed:\n" + "\n".join(errors))
        proc = subprocess.run(link, capture_output=True, text=True)
        if proc.returncode != 0:
            raise NativeUnavailable("the native link failed:\n" + proc.stderr.strip()[-3000:])
        tmp_out.replace(target)


def load() -> types.ModuleType:
    """The extension module, built into :func:`cache_dir` first if needed.

    Raises:
        NativeUnavailable: no compiler or headers, or the build failed (the reason is kept: a
            later call raises it again at once instead of rebuilding).
    """
    global _module, _failure
    if _module is not None:
        return _module
    if _failure is not None:
        raise NativeUnavailable(_failure)
    try:
        missing = _missing()
        if missing is not None:
            raise NativeUnavailable(missing)
        directory = cache_dir()
        suffix = importlib.machinery.EXTENSION_SUFFIXES[0]
        target = directory / f"{MODULE}{suffix}"
        if not target.exists():
            directory.mkdir(parents=True, exist_ok=True)
            with open(directory / "build.lock", "w") as lock:
                fcntl.flock(lock, fcntl.LOCK_EX)  # another process may be building it now
                if not target.exists():
                    _build(target)
        spec = importlib.util.spec_from_file_location(MODULE, target)
        if spec is None or spec.loader is None:
            raise NativeUnavailable(f"cannot load {target}")
        module = importlib.util.module_from_spec(spec)
        try:
            spec.loader.exec_module(module)
        except ImportError as exc:
            raise NativeUnavailable(f"cannot load {target}: {exc}") from None
    except NativeUnavailable as exc:
        _failure = str(exc)
        raise
    _module = module
    return module
