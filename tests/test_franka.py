"""rt/franka.py against franka-sim over libfranka's own protocol (tests/franka_sim_harness.py).

The server runs in its own cached venv (built on first use: about 40-55 s from the registry);
every test here holds the host-wide lock while its server lives.
"""

from __future__ import annotations

import functools
import json
import math
import subprocess
import sys
from pathlib import Path

import franka_sim_harness as harness
import numpy as np
import pinocchio as pin
import pytest

from bench.franka_run import build
from bench.franka_scenarios import run_in_subprocess
from rt.franka import FrankaConfig, FrankaDriver, limit_rate

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def fr3():
    robot, _ = build(FrankaConfig())
    return robot


@pytest.fixture
def sim():
    with harness.franka_sim_server() as pid:
        yield pid


# -- no server ---------------------------------------------------------------------------------

def test_limit_rate_clamps_each_joint_to_1000_nm_per_s_over_one_millisecond():
    last = np.zeros(7)
    out = np.empty(7)
    limit_rate(np.array([5.0, -5.0, 0.5, 0, 0, 0, 0]), last, 1000.0, out)
    np.testing.assert_allclose(out, [1.0, -1.0, 0.5, 0, 0, 0, 0])


def test_config_from_toml_reads_the_franka_table_and_refuses_unknown_keys(tmp_path):
    p = tmp_path / "fr3.toml"
    p.write_text('[franka]\nload_mass = 0.5\nload_com = [0, 0, 0.05]\ndt_source = "robot"\n')
    c = FrankaConfig.from_toml(p, host="10.0.0.2")
    assert (c.host, c.load_mass, c.load_com, c.dt_source) == ("10.0.0.2", 0.5, (0, 0, 0.05),
                                                             "robot")
    p.write_text("[franka]\nload_mas = 0.5\n")
    with pytest.raises(ValueError, match="load_mas"):
        FrankaConfig.from_toml(p)


class _FakeState:
    def __init__(self, wrench_on_env):
        self.q = [0.0, -0.3, 0.0, -2.0, 0.0, 1.7, 0.8]
        self.dq = [0.0] * 7
        self.K_F_ext_hat_K = list(wrench_on_env)
        self.control_command_success_rate = 1.0


class _Dur:
    def to_sec(self):
        return 1e-3


class _FakeControl:
    def __init__(self, s):
        self.s = s

    def readOnce(self):
        return self.s, _Dur()


def test_wrench_is_negated_and_moved_from_k_to_the_flange(fr3):
    """The robot's wrench on the environment, +1 N along K's x with K 0.1 m along the flange's z
    and turned 90° about z, is −1 N along the flange's y acting on the arm, with its moment."""
    drv = FrankaDriver(FrankaConfig(), fr3.model)
    F_T_K = np.eye(4)
    F_T_K[:3, :3] = pin.utils.rotate("z", np.pi / 2)
    F_T_K[2, 3] = 0.1
    drv.set_wrench_frame(F_T_K)
    drv.control, drv.active = _FakeControl(_FakeState([1.0, 0, 0, 0, 0, 0])), True
    state = drv.new_state()
    assert drv.read(state)
    f = np.array([0.0, -1.0, 0.0])
    np.testing.assert_allclose(state.wrench[:3], f, atol=1e-12)
    np.testing.assert_allclose(state.wrench[3:], np.cross([0, 0, 0.1], f), atol=1e-12)


# -- against franka-sim ------------------------------------------------------------------------

def test_cli_pid_law_holds_the_fr3_5_s_with_no_reflex(sim, tmp_path):
    out = tmp_path / "out.json"
    r = subprocess.run([sys.executable, "-m", "bench.cli", "run", "--franka", "127.0.0.1",
                        "--duration", "5", "--json", str(out)], cwd=ROOT, capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 0, r.stdout + r.stderr
    rep = json.loads(out.read_text())
    fr = rep["franka"]
    assert rep["faults"] == [] and fr["reflexes"] == 0, fr["errors"]
    assert rep["cycles"] == 5000
    # libfranka's control_command_success_rate is a figure of the host's timing (the sim and the
    # loop share two cores: 0.88 once under a test suite), not of the law: reported, not bounded.
    assert 0.0 < fr["success_rate_min"] <= 1.0
    assert fr["max_torque_rate_nm_s"] <= 1000.0
    assert rep["response"]["max_excursion_mm"] <= 5.0


@functools.cache
def _scenario(*argv: str) -> dict:
    """One scenario of bench/franka_scenarios.py in its own process (pylibfranka allows one
    session per process) against its own franka-sim server (a fresh arm at the sim's start
    pose); cached, so the tests that read the same run share it."""
    with harness.franka_sim_server():
        rep = run_in_subprocess(*argv, timeout=180.0)
    assert rep["ok"], (argv, rep["faults"], rep["franka"]["errors"])
    assert rep["franka"]["max_torque_rate_nm_s"] <= 1000.0 + 1e-6
    return rep


def test_push_fed_as_wrench_estimate_moves_the_endpoint_f_over_k_along_the_push():
    """Fails if the driver's wrench sign is wrong: the arm would move against the push."""
    rep = _scenario("push", "--axis", "x", "--push", "5", "--seconds", "3")
    dx = rep["final_offset_mm"][0]
    assert dx == pytest.approx(rep["expected_mm"], rel=0.15), (dx, rep["expected_mm"])


# Gravity: franka-sim compensates gravity exactly (MuJoCo gravcomp), as the robot does; the
# driver must send τ − ĝ. Kept in (τ), the arm is pushed up by ĝ; removed twice (τ − 2ĝ), it
# hangs on its own weight. The PID integrator catches both within about a second, so the bound
# is on the largest excursion of a 1.5 s hold.
GRAVITY_HOLD_MM = 2.0  # [mm] the right removal: largest excursion of the hold
GRAVITY_WRONG_MM = 20.0  # [mm] a wrong removal: at least this (measured 80-95 mm)


def test_gravity_removal_holds_and_a_wrong_one_moves_the_arm_beyond_the_bound():
    right = _scenario("hold", "--seconds", "1.5")
    assert right["max_excursion_mm"] <= GRAVITY_HOLD_MM, right["max_excursion_mm"]
    kept = _scenario("hold", "--seconds", "1.5", "--gravity", "kept")
    doubled = _scenario("hold", "--seconds", "1.5", "--gravity", "doubled")
    print("gravity hold, largest excursion [mm]:", {r["gravity"]: round(r["max_excursion_mm"], 2)
                                                     for r in (right, kept, doubled)})
    for rep in (kept, doubled):
        assert rep["max_excursion_mm"] >= GRAVITY_WRONG_MM, (rep["gravity"], rep["max_excursion_mm"])
    assert kept["peak_offset_mm"][2] > 0.0 > doubled["peak_offset_mm"][2], (
        kept["peak_offset_mm"], doubled["peak_offset_mm"])


# The step response. A load step f = K_o·3 cm (upwards, on the control point: the sim has no
# force input, so the driver adds Jᵀf to the command and libfranka's estimate says f) moves the
# target impedance M_o ë + B_o ė + K_o e = f by 3 cm (M_o 2 kg, K_o 79 N/m: 1 Hz, ζ 0.4). The
# PID law must follow it: the paper's experiment (Fig. 6) on the FR3. Tolerances (README):
STEP = ("--step", "0.03", "--step-at", "0.5", "--seconds", "3.5")
RMS_DEVIATION_PCT = 20.0  # RMS(measured − ideal) over the 3 s after the step, % of the step
OVERSHOOT_PP = 15.0  # |overshoot − ideal's 25.4 %|, percentage points
PEAK_TIME_S = 0.15  # |peak time − ideal's 0.55 s|
FINAL_ERROR_PCT = 10.0  # steady-state error (mean of the last 0.5 s), % of the step


def test_pid_load_step_response_matches_the_target_impedance():
    s = _scenario("load", "--mode", "pid", *STEP)["step"]
    m, i = s["measured"], s["ideal"]
    print("PID load step:", {k: s[k] for k in ("measured", "ideal", "rms_deviation_pct",
                                                "final_error_mm")})
    assert s["rms_deviation_pct"] <= RMS_DEVIATION_PCT, s
    assert abs(m["overshoot_pct"] - i["overshoot_pct"]) <= OVERSHOOT_PP, s
    assert abs(m["peak_time_s"] - i["peak_time_s"]) <= PEAK_TIME_S, s
    assert abs(s["final_error_mm"]) <= FINAL_ERROR_PCT / 100.0 * s["step_mm"], s


def test_modes_on_the_sims_friction_pid_removes_the_steady_state_error():
    """The paper's comparison on franka-sim's joint friction (frictionloss 0.2 N·m, damping
    0.003 N·m·s/rad, armature 0.2 kg·m² the controller does not model): the same load step in
    the three modes. PID's steady-state error is well under half the conventional law's; PD's
    transient is nearer the target impedance's (rise time) than the conventional law's, but
    its steady-state error is not reliably smaller on this sim (measured 3.0-3.5 mm against
    3.2-3.9 mm: the arm sticks where the wrist's friction band first catches it), so that is
    reported, not asserted."""
    runs = {mode: _scenario("load", "--mode", mode, *STEP)["step"]
            for mode in ("conventional", "pd", "pid")}
    err = {mode: abs(s["final_error_mm"]) for mode, s in runs.items()}
    # A response that never reached 90 % of the step within the run has no rise time: farthest.
    rise = {mode: abs(s["measured"]["rise_time_s"] - s["ideal"]["rise_time_s"])
            if math.isfinite(s["measured"]["rise_time_s"]) else math.inf
            for mode, s in runs.items()}
    print("modes on franka-sim's friction:", {m: {"steady_state_error_mm": round(err[m], 2),
          "rise_time_s": s["measured"]["rise_time_s"], "rms_deviation_pct":
          round(s["rms_deviation_pct"], 1)} for m, s in runs.items()})
    assert err["pid"] <= 0.5 * err["conventional"], err
    assert rise["pd"] < rise["conventional"] and rise["pid"] < rise["conventional"], rise
    assert runs["pid"]["rms_deviation_pct"] < runs["conventional"]["rms_deviation_pct"], runs


def test_pid_target_step_reaches_the_new_target():
    """A step of the target X_d itself: the law moves X_m with it (δ = X_m − X_d is kept), so
    the arm follows the compensator's closed loop (2 Hz, ζ 0.7 and the integral pole), not the
    target impedance; it must reach the target within 10 % of the step, without a reflex."""
    s = _scenario("step", "--mode", "pid", *STEP)["step"]
    assert abs(s["final_error_mm"]) <= FINAL_ERROR_PCT / 100.0 * s["step_mm"], s
