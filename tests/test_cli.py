"""The ``impedance`` command line (bench/cli.py, bench/args.py, bench/pool.py).

- A bad flag value is refused at parse time, before any work: one line
  ``impedance <cmd>: error: argument --flag: ...`` and exit code 2 (1 means "ran and failed").
  Every valued flag of demo, bench, validate and contact is in :data:`BAD`; run and faults have
  their own parsers (bench/run_cmd.py, bench/faults.py).
- The library's refusals of the user's input (unknown frame, bad URDF, refused gains) are one
  line and exit 2 too; a genuine bug keeps its traceback.
- Ctrl-C during a pool sweep stops within seconds: exit 130, the finished rows printed, the
  workers gone.
"""

from __future__ import annotations

import argparse
import os
import select
import signal
import subprocess
import sys
import time
from pathlib import Path

import psutil
import pytest

from bench import cli
from bench.args import input_file, int_range, output_dir, output_file, positive_float
from bench.pool import PoolInterrupted, run_pool

ROOT = Path(__file__).resolve().parents[1]
FLOATS = ("nan", "inf", "-inf", "abc", "1e400")  # 1e400 parses as inf
NEG = ("-1",)
INTS = ("nan", "1e9", "2.5", "abc", "-1")

#: Sub-commands whose parsers are checked here.
COMMANDS = ("demo", "bench", "validate", "contact", "run", "faults")
#: Bad values of every valued flag, per sub-command (the files come from the fixture ``paths``).
BAD: dict[str, dict[str, tuple[str, ...]]] = {
    "demo": {
        "--duration": (*FLOATS, *NEG, "0", "1", "1e9"),
        "--seed": (*INTS, str(2**32), str(10**30)),
        "--friction-scale": (*FLOATS, *NEG, "11", "1e9"),
        "--jobs": (*INTS, "0", "257", "1000000"),
        "--json": ("@proc", "@under_file", "@dir"),
        "--plot": ("@proc_png", "@under_file_png", "@dir", "fig.xyz", "fig"),
        "--plant": ("bullet",),
    },
    "bench": {
        "--priority": (*INTS, "0", "100"),
        "--duration": (*FLOATS, *NEG, "0", "1e9"),
        "--json": ("@proc", "@under_file", "@dir"),
        "--plot": ("@proc", "@file"),
        "--compare": ("@missing", "@dir"),
    },
    "validate": {
        "--robot": ("no_such_arm", ""),
        "--urdf": ("@missing", "@dir"),
        "--urdf-dir": ("@missing", "@file"),
        "--lock": ("", "=0.1", "elbow=nan", "elbow=up"),
        "--home": ("", "0,,1", "0,x", "inf"),
        "--torque-limit": ("", "10,nan", "ten"),
        "--transmissions": ("off", ""),
        "--plant": ("bullet",),
        "--plant-variant": ("heavier",),
        "--json": ("@proc", "@under_file", "@dir"),
        "--markdown": ("@proc", "@under_file", "@dir"),
        "--scheduler": ("localhost", "tcp://host", "tcp://host:99999", "http://host:8786", ""),
        "--jobs": (*INTS, "0", "257"),
        "--seed": (*INTS, str(2**32)),
    },
    "contact": {
        "--robot": ("no_such_arm",),
        "--axis": ("w",),
        "--armature": (*FLOATS, *NEG, "1e9"),
        "--effective-mass": (*FLOATS, *NEG, "0", "1e9"),
        "--model-mass": (*FLOATS, *NEG, "0", "1e9"),
        "--inertia": (*FLOATS, *NEG, "0", "1e9"),
        "--frequency": (*FLOATS, *NEG, "0", "1e9"),
        "--damping-ratio": (*FLOATS, *NEG, "1e9"),
        "--comp-frequency": (*FLOATS, *NEG, "0", "1e9"),
        "--comp-damping-ratio": (*FLOATS, *NEG, "0", "1e9"),
        "--mode": ("conventional",),
        "--actuator-hz": (*FLOATS, *NEG, "0", "1e9"),
        "--sensor-hz": (*FLOATS, *NEG, "1e9"),
        "--accel-filter-hz": (*FLOATS, *NEG, "1e9"),
        "--delay": (*FLOATS, *NEG, "1e9"),
        "--sample-period": (*FLOATS, *NEG, "1e9"),
        "--env-damping-ratio": (*FLOATS, *NEG, "1e9"),
        "--k-min": (*FLOATS, *NEG, "0", "1e12"),
        "--k-max": (*FLOATS, *NEG, "0", "1e12"),
        "--points": (*INTS, "0", "1000000000"),
        "--locus-stiffness": (*FLOATS, *NEG, "0", "1e12"),
        "--s-min": (*FLOATS, *NEG, "0", "1e9"),
        "--s-max": (*FLOATS, *NEG, "0", "1e9"),
        "--locus-points": (*INTS, "0", "1000000000"),
        "--sim-stiffness": (*FLOATS, *NEG, "0", "1e12"),
        "--sim-refinements": (*INTS, "21"),
        "--high-scale": (*FLOATS, *NEG, "0", "1e9"),
        "--plant": ("bullet",),
        "--json": ("@proc", "@under_file", "@dir"),
        "--plot": ("@proc", "@file"),
    },
    "run": {
        "--robot": ("no_such_arm",),
        "--mode": ("fast",),
        "--zeta": (*FLOATS, *NEG, "0", "1e9"),
        "--rate": (*FLOATS, *NEG, "0", "1e9"),
        "--duration": (*FLOATS, *NEG, "0", "1e9"),
        "--load": (*FLOATS, *NEG, "1e9"),
        "--load-at": (*FLOATS, *NEG, "1e9"),
        "--mass-scale": (*FLOATS, *NEG, "0", "1e9"),
        "--seed": (*INTS, str(2**32)),
        "--plant": ("bullet",),
        "--overrun": ("later",),
        "--loop": ("cuda", ""),
        "--busy-wait-us": (*FLOATS, *NEG, "1e9"),
        "--fifo": (*INTS, "0", "100"),
        "--cpu": (*INTS, "100000"),
        "--server-cpu": (*INTS, "100000"),
        "--timer-slack-ns": (*INTS, "0"),
        "--max-missed-commands": (*INTS, "0"),
        "--stale-cycles": (*INTS, "0"),
        "--max-misses": (*INTS, "1e9"),
        "--stop-category": ("3", "-1", "nan", "one"),
        "--json": ("@proc", "@under_file", "@dir"),
        "--npz": ("@proc", "@under_file", "@dir"),
        "--franka": ("", "a b", "http://10.0.0.2", "10.0.0.2:1337", "a" * 254),
        "--franka-config": ("@missing", "@dir"),
    },
    "faults": {
        "--robot": ("no_such_arm",),
        "--stop-category": ("3", "nan"),
        "--after": (*FLOATS, *NEG, "0", "1", "1e9"),
        "--json": ("@proc", "@under_file", "@dir"),
        "--only": ("no_such_fault",),
        "--plant": ("bullet",),
    },
}
#: Values at the edge that stay valid (0 where 0 means "none", "ideal" or "continuous").
GOOD: dict[str, dict[str, tuple[str, ...]]] = {
    "demo": {"--duration": ("2", "600"), "--seed": ("0", str(2**32 - 1)), "--friction-scale": ("0",),
             "--jobs": ("1",), "--plot": ("fig.pdf", "FIG.PNG")},
    "bench": {"--priority": ("1", "99"), "--duration": ("0.1",)},
    "validate": {"--scheduler": ("tcp://10.0.0.1:8786", "localhost:8786"), "--seed": ("0",)},
    "contact": {"--armature": ("0",), "--damping-ratio": ("0",), "--sensor-hz": ("0",),
                "--accel-filter-hz": ("0",), "--delay": ("0",), "--sample-period": ("0",),
                "--env-damping-ratio": ("0",), "--k-max": ("1e9",), "--sim-refinements": ("0",)},
}
#: Flags only the library can check (a frame exists only in its URDF): see the library tests.
# --match: no arm matched; --frame, --base: not in the URDF (both below)
CHECKED_AFTER_PARSING = {"validate": {"--frame", "--base", "--match"}}
CASES = [(cmd, flag, value) for cmd, flags in BAD.items() for flag, values in flags.items()
         for value in values]
GOOD_CASES = [(cmd, flag, value) for cmd, flags in GOOD.items() for flag, values in flags.items()
              for value in values]


@pytest.fixture(scope="module")
def parser() -> argparse.ArgumentParser:
    return cli.build_parser()


@pytest.fixture(scope="module")
def paths(tmp_path_factory: pytest.TempPathFactory) -> dict[str, str]:
    tmp = tmp_path_factory.mktemp("cli")
    regular = tmp / "regular.txt"
    regular.write_text("not a directory\n")
    return {
        "@proc": "/proc/no_such_dir/out.json",  # cannot be created, even by root
        "@proc_png": "/proc/no_such_dir/fig.png",
        "@under_file": str(regular / "sub" / "out.json"),
        "@under_file_png": str(regular / "fig.png"),
        "@dir": str(tmp),
        "@file": str(regular),
        "@missing": str(tmp / "missing.json"),
    }


def _argv(cmd: str, flag: str, value: str, paths: dict[str, str]) -> list[str]:
    value = paths.get(value, value)
    argv = [cmd, flag, value]
    if flag == "--compare":
        argv.append(paths["@file"])
    return argv


def _subparser(parser: argparse.ArgumentParser, cmd: str) -> argparse.ArgumentParser:
    (sub,) = (a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return sub.choices[cmd]


@pytest.mark.parametrize("cmd", COMMANDS)
def test_every_valued_flag_is_validated_and_listed_here(parser, cmd):
    """A new flag gets a bench.args type (or choices) and a row in BAD, or this fails."""
    sub = _subparser(parser, cmd)
    valued = {a.option_strings[-1]: a for a in sub._actions
              if a.option_strings and a.nargs != 0 and a.dest != "help"}
    later = CHECKED_AFTER_PARSING.get(cmd, set())
    assert set(valued) - later == set(BAD[cmd])
    for flag, action in valued.items():
        if flag in later:
            continue
        assert action.choices is not None or action.type not in (None, int, float, str, Path), flag


@pytest.mark.parametrize(("cmd", "flag", "value"), CASES)
def test_bad_flag_value_is_one_line_and_exit_2_at_parse_time(parser, paths, capsys, cmd, flag,
                                                             value):
    with pytest.raises(SystemExit) as stop:
        parser.parse_args(_argv(cmd, flag, value, paths))
    assert stop.value.code == 2
    err = capsys.readouterr().err
    assert err.endswith("\n") and err.count("\n") == 1, err
    assert err.startswith(f"impedance {cmd}: error: argument {flag}"), err


@pytest.mark.parametrize(("cmd", "flag", "value"), GOOD_CASES)
def test_edge_values_that_mean_something_still_parse(parser, tmp_path, monkeypatch, cmd, flag,
                                                     value):
    monkeypatch.chdir(tmp_path)
    args = parser.parse_args([cmd, flag, value])
    assert args.func is not None


def test_output_path_check_creates_nothing(tmp_path):
    target = tmp_path / "a" / "b" / "out.json"
    assert output_file()(str(target)) == target
    assert output_dir()(str(tmp_path / "figs")) == tmp_path / "figs"
    assert sorted(tmp_path.iterdir()) == []  # the probe file is gone, no directory made


def test_types_name_what_is_valid():
    with pytest.raises(argparse.ArgumentTypeError, match=r"finite number > 0 and <= 10 \[Hz\]"):
        positive_float(10.0, unit="Hz")("nan")
    with pytest.raises(argparse.ArgumentTypeError, match="integer >= 1 and <= 4"):
        int_range(1, 4)("5")
    with pytest.raises(argparse.ArgumentTypeError, match="no such file"):
        input_file()("/no/such/file.urdf")
    assert positive_float()("1e-300") == 1e-300 and int_range(0)("007") == 7


# --- library errors and bugs after parsing ------------------------------------------------------

@pytest.mark.parametrize(("argv", "expected"), [
    (["validate", "--urdf", "@urdf", "--frame", "no_such_frame"], "frame 'no_such_frame' not found"),
    (["validate", "--urdf", "@file", "--frame", "tool"], "file is empty"),
    (["validate", "--urdf", "@urdf"], "--urdf needs --frame FRAME"),
    (["validate", "--frame", "tool"], "--frame is the control frame of --urdf"),
    (["validate", "--home", "0,0"], "--home set the arm of --urdf PATH, which is missing"),
    (["validate", "--urdf", "@urdf", "--frame", "tool", "--base", "no_link"],
     "base link 'no_link' not found"),
    (["validate", "--urdf", "@urdf", "--frame", "tool", "--lock", "wrist"],
     "cannot lock unknown joints ['wrist']"),
    (["validate", "--urdf", "@urdf", "--frame", "tool", "--home", "0,0,0"],
     "home must be 2 finite joint values (shoulder_pitch, elbow)"),
    (["validate", "--urdf", "@urdf", "--frame", "tool", "--torque-limit", "10,-1"],
     "is not positive and finite for joints ['elbow']"),
    (["contact", "--frequency", "500"], "error dynamics must be faster"),
    (["bench", "--compare", "@file", "@file"], "is not a JSON report"),
])
def test_library_refusal_of_user_input_is_one_line_and_exit_2(paths, capsys, argv, expected):
    from controller.robots import URDF_DIR

    table = {**paths, "@urdf": str(URDF_DIR / "artra2.urdf")}
    (Path(paths["@file"])).write_text("")
    assert cli.main([table.get(a, a) for a in argv]) == 2
    captured = capsys.readouterr()
    assert captured.err.count("\n") == 1 and expected in captured.err, captured.err
    assert captured.err.startswith(f"impedance {argv[0]}: error: ")


def test_a_bug_keeps_its_traceback_and_ctrl_c_is_130(monkeypatch, capsys):
    import bench.contact

    def bug(args):
        raise RuntimeError("a bug")

    monkeypatch.setattr(bench.contact, "run", bug)
    with pytest.raises(RuntimeError, match="a bug"):
        cli.main(["contact"])

    def interrupted(args):
        raise KeyboardInterrupt

    monkeypatch.setattr(bench.contact, "run", interrupted)
    assert cli.main(["contact"]) == 130
    assert capsys.readouterr().err == "impedance contact: interrupted\n"


# --- Ctrl-C during a pool sweep -----------------------------------------------------------------

def _slow_square(x: int) -> int:
    time.sleep(0.05 if x == 0 else 30.0)
    return x * x


def test_run_pool_interrupted_keeps_the_results_and_ends_the_workers():
    before = {p.pid for p in psutil.Process().children(recursive=True)}

    def interrupt(i, result, n_done):
        raise KeyboardInterrupt  # Ctrl-C just as the first result arrives

    t0 = time.perf_counter()
    with pytest.raises(PoolInterrupted) as stop:
        run_pool(_slow_square, [0, 1, 2, 3], workers=2, on_done=interrupt)
    assert time.perf_counter() - t0 < 5.0
    assert stop.value.done == {0: 0} and stop.value.total == 4 and stop.value.cancelled == 3
    left = [p for p in psutil.Process().children(recursive=True) if p.pid not in before]
    assert not [p for p in left if p.is_running() and p.status() != psutil.STATUS_ZOMBIE]


#: ``impedance validate --all`` with the battery cut to a fraction of a second per phase: the
#: sweep takes ~30 s on two busy cores, two arms finish in the first seconds. (The workers are
#: forked: they see the shortened battery.)
#: The child restores Python's SIGINT handler first: a test run started in the background of a
#: shell without job control (``bash .ci/run &``) inherits SIGINT ignored, and Python then
#: installs no handler, so the Ctrl-C never arrived and the sweep ran to its end.
VALIDATE_ALL_SHORT = """
import signal
signal.signal(signal.SIGINT, signal.default_int_handler)
import sys
import controller.validation.battery as v
for name, value in {"HOLD_S": 0.15, "FORCE_S": 0.15, "TRACK_S": 0.05, "TRACK_REST_S": 0.05,
                    "SINGULAR_S": 0.05, "WINDOW_S": 0.05}.items():
    setattr(v, name, value)
from bench.cli import main
sys.exit(main(["validate", "--all", "--jobs", "2"]))
"""


def test_ctrl_c_stops_validate_all_within_seconds_with_the_finished_rows():
    """Ctrl-C (SIGINT to the process group, as a terminal sends it) after two arms finished."""
    proc = subprocess.Popen([sys.executable, "-c", VALIDATE_ALL_SHORT], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            start_new_session=True)
    assert proc.stderr is not None
    try:
        progress = b""
        deadline = time.monotonic() + 60.0
        while b" 2/22 " not in progress and proc.poll() is None and time.monotonic() < deadline:
            if select.select([proc.stderr], [], [], 0.05)[0]:
                progress += os.read(proc.stderr.fileno(), 65536)
        assert b" 2/22 " in progress, progress
        workers = psutil.Process(proc.pid).children(recursive=True)
        assert workers  # the pool is running
        t0 = time.monotonic()
        os.killpg(proc.pid, signal.SIGINT)
        out_b, err_b = proc.communicate(timeout=10.0)
        elapsed = time.monotonic() - t0
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.communicate()
    out, err = out_b.decode(), (progress + err_b).decode()
    assert proc.returncode == 130, out + err
    assert elapsed < 2.0, elapsed
    assert "Traceback" not in err, err
    finished = int(out.split("Interrupted: ", 1)[1].split(" of 22 arms finished")[0])
    assert 2 <= finished < 22 and f"{22 - finished} cancelled" in out, out
    labels = [line.split()[-1] for line in err.split("\r") if "/22" in line]
    for label in labels[:2]:
        assert any(line.startswith(label + " ") for line in out.splitlines()), (label, out)
    time.sleep(0.2)
    assert not [p.pid for p in workers if p.is_running() and p.status() != psutil.STATUS_ZOMBIE]


def test_ctrl_c_during_a_dask_sweep_cancels_the_rest_and_keeps_what_finished(monkeypatch):
    distributed = pytest.importorskip("distributed")
    from bench import validate as val

    def interrupt(done, total, label, start, stream):
        raise KeyboardInterrupt  # Ctrl-C as the first result arrives

    monkeypatch.setattr(val, "_progress", interrupt)
    jobs = [val.ArmJob(robot="no_such_arm", seed=s) for s in range(4)]  # each fails at once
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False,
                                  dashboard_address=None) as cluster, \
            distributed.Client(cluster) as client:
        with pytest.raises(PoolInterrupted) as stop:
            val.run_dask(jobs, client, progress=True)
    assert stop.value.total == 4 and 1 <= len(stop.value.done) <= 4
    assert all(not r["passed"] for r in stop.value.done.values())
