"""rt/franka.py against franka-sim over libfranka's own protocol (tests/franka_sim_harness.py).

The server runs in its own cached venv (built on first use: about 40-55 s from the registry);
every test here holds the host-wide lock while its server lives.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import franka_sim_harness as harness
import numpy as np
import pinocchio as pin
import pytest

from bench.franka_run import build
from rt.franka import FrankaConfig, FrankaDriver, PacedClock, limit_rate
from rt.loop import ControlLoop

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

def _args(**kw):
    base = {"franka": "127.0.0.1", "duration": 5.0, "mode": "pid", "stale_cycles": 10,
            "stop_category": 1}
    base.update(kw)
    return argparse.Namespace(**base)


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
    assert fr["success_rate_min"] >= 0.95
    assert fr["max_torque_rate_nm_s"] <= 1000.0
    assert rep["response"]["max_excursion_mm"] <= 5.0


def _push_run(fr3, push_world, seconds, remove_gravity=True, negate=True):
    """Run the PID law while a push on the arm (world axes) [N] is fed as libfranka's wrench
    estimate, through the driver's own mapping; return the endpoint trace [m] and the driver."""
    config = FrankaConfig(remove_gravity=remove_gravity)
    robot, ctrl = build(config)
    from controller.stop import JointStop
    from rt.watchdog import Watchdog, WatchdogConfig

    wd = Watchdog(7, 7, WatchdogConfig(torque_limit=robot.torque_limit,
                                       max_consecutive_misses=0), stop=JointStop(robot))
    data = robot.model.createData()
    fid = robot.model.getFrameId("link8")
    trace = []
    with FrankaDriver(config, robot.model) as drv:
        real = drv.control

        class Inject:  # libfranka's estimate: the wrench the robot exerts on the environment
            def readOnce(self):
                s, d = real.readOnce()
                pin.framesForwardKinematics(robot.model, data, np.asarray(s.q))
                R = data.oMf[fid].rotation
                on_env = -np.asarray(push_world) if negate else np.asarray(push_world)
                s.K_F_ext_hat_K = list(np.r_[R.T @ on_env, 0, 0, 0])
                return s, d

            def writeOnce(self, cmd):
                real.writeOnce(cmd)

        drv.control = Inject()
        loop = ControlLoop(drv, 1e-3, watchdog=wd, clock=PacedClock())
        st = loop.read_once()
        ctrl.reset(st.q, st.v)

        def cb(state, period):
            pin.framesForwardKinematics(robot.model, data, state.q)
            trace.append(data.oMf[fid].translation.copy())
            return ctrl.update(state.q, state.v, state.wrench, period)

        result = loop.run(cb, duration_s=seconds)
    return np.array(trace), drv, result, ctrl


def test_push_fed_as_wrench_estimate_moves_the_endpoint_f_over_k_along_the_push(sim, fr3):
    """Fails if the driver's wrench sign is wrong: the arm would move against the push."""
    push = 5.0  # [N] along world x
    trace, drv, result, ctrl = _push_run(fr3, [push, 0, 0], 3.0)
    assert drv.stats.reflexes == 0 and not result.faults, drv.stats.errors
    k = float(np.asarray(ctrl.impedance.stiffness)[0])  # [N/m]
    dx = float(np.mean(trace[-300:, 0] - trace[0, 0]))
    assert dx == pytest.approx(push / k, rel=0.15), (dx, push / k)
