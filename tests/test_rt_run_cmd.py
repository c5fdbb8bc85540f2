"""``impedance run``: the controller in the loop against the arm in its own process.

The run's timing is reported, never asserted (the machine is shared and noisy): the watchdog's
timing limits are relaxed here so that a preempted cycle cannot turn into a fault, and what is
checked is that the loop ran every cycle, the controller stayed stable and the report has the
documented schema.
"""

from __future__ import annotations

import argparse
import json

import pytest

from bench import run_cmd

pytest.importorskip("pinocchio")

TOLERANT = ["--max-misses", "0", "--stale-cycles", "1000", "--max-missed-commands", "5000"]


def test_add_parser_registers_run_with_its_defaults():
    parser = argparse.ArgumentParser()
    run_cmd.add_parser(parser.add_subparsers())
    args = parser.parse_args(["run"])
    assert args.func is run_cmd.main
    assert (args.robot, args.rate, args.duration, args.load, args.load_at) == (
        "artra2", 1000.0, 5.0, 0.5, 1.0)


def test_five_second_run_at_1khz_is_stable_and_reports_the_schema(tmp_path, capsys):
    parser = argparse.ArgumentParser()
    run_cmd.add_parser(parser.add_subparsers())
    path = tmp_path / "run.json"
    args = parser.parse_args(["run", "--quiet", "--json", str(path), *TOLERANT])
    code = args.func(args)
    printed = capsys.readouterr().out
    report = json.loads(path.read_text())
    assert code == 0, printed
    for key in ("rate_hz", "cycles", "missed_deadlines", "faults", "wake_latency_us",
                "compute_us", "realtime"):
        assert key in report
    for key in ("p50", "p99", "p999", "max"):
        assert report["wake_latency_us"][key] >= 0 and report["compute_us"][key] > 0
    assert set(report["realtime"]) >= {"sched_fifo", "mlockall", "affinity"}
    assert report["rate_hz"] == 1000 and isinstance(report["rate_hz"], int)
    assert report["cycles"] == 5000
    assert report["faults"] == [] and report["stable"] is True
    r = report["response"]
    # The load sags the endpoint by about m g / K_o = 62 mm; PID removes the steady error.
    sag = -0.5 * 9.81 / 78.957 * 1e3  # [mm] m g / K_o
    assert abs(r["final_dz_mm"] - sag) < 5.0
    assert r["final_speed_mm_s"] < 50.0
    assert "wake-up latency" in printed and "controller stable: yes" in printed


def test_invalid_arguments_name_the_value(capsys):
    parser = argparse.ArgumentParser(prog="impedance")
    run_cmd.add_parser(parser.add_subparsers())
    with pytest.raises(SystemExit) as stop:
        parser.parse_args(["run", "--rate", "-5"])
    assert stop.value.code == 2
    assert "argument --rate: '-5' is out of range" in capsys.readouterr().err
