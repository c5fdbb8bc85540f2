"""``impedance run --plant mujoco``: the arm server runs MuJoCo's arm (bench/run_cmd.py).

Kept apart from tests/test_rt_run_cmd.py (the Pinocchio plant's run); the timing is not
asserted (shared machine), only that every cycle ran, no fault latched and the report says
which plant served the arm.
"""

from __future__ import annotations

import argparse
import json

from bench import run_cmd

TOLERANT = ["--max-misses", "0", "--stale-cycles", "1000", "--max-missed-commands", "5000"]


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="impedance")
    run_cmd.add_parser(parser.add_subparsers())
    return parser


def test_run_parses_the_plant_and_defaults_to_pinocchio():
    assert _parser().parse_args(["run"]).plant == "pinocchio"
    assert _parser().parse_args(["run", "--plant", "mujoco"]).plant == "mujoco"


def test_make_arm_builds_the_mujoco_plant():
    from rt.mujoco_sim import MujocoArm

    arm = run_cmd.make_arm("artra2", 1.1, 1, "mujoco")
    assert isinstance(arm, MujocoArm) and arm.config.mass_scale == 1.1


def test_short_run_on_the_mujoco_arm_server(tmp_path, capsys):
    path = tmp_path / "run.json"
    args = _parser().parse_args(["run", "--plant", "mujoco", "--quiet", "--duration", "3",
                                 "--load-at", "0.5", "--json", str(path), *TOLERANT])
    code = args.func(args)
    printed = capsys.readouterr().out
    report = json.loads(path.read_text())
    assert code == 0, printed
    assert report["settings"]["plant"] == "mujoco"
    assert report["cycles"] == 3000 and report["faults"] == [], report["faults"]
    assert report["stable"] is True, report["response"]
    # 2.5 s after the 0.5 kg load (past the ζ 0.4 transient, which overshoots by a quarter) the
    # endpoint has sagged towards m g / K_o = 62 mm, not beyond.
    assert -75.0 < report["response"]["final_dz_mm"] < -20.0, report["response"]
