"""Smoke test of ``impedance bench all --quick --json``: structure and finiteness, never timings.

Plus the behaviour the benchmarks rely on: every implementation computes the same torques, the
cyclictest parser and the JSON comparison.

Every baseline that pip installs (MuJoCo: the ``test`` extra) must produce real statistics; a
``{"skipped": ...}`` entry is accepted only for what pip cannot install and the machine lacks:
the C++ floor without g++ (:func:`bench.cpp_floor.availability`) and ``cyclictest`` without
``rt-tests``, and then the reason must say so.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
STATS = ("n", "p50", "p99", "p99_9", "max")
LEAN = ("lean_python", "lean_python_float", "lean_mujoco", "lean_mujoco_float")
FIRST = ("naive_first_attempt", "mujoco_first_attempt")
TIMED_ONLY = ("python_pin_calls", "ours_qp_allocation", "ours_python_qp_allocation",
              "ours_clip_tight")


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    env.setdefault("MPLBACKEND", "Agg")
    return env


def _finite(x: Any) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def _missing_tool(key: str) -> str | None:
    """Why the machine cannot run ``key`` (a tool outside pip), or None when it can."""
    if key == "cpp_floor":
        from bench import cpp_floor

        missing = cpp_floor.availability()
        return None if missing is None else missing.reason
    if key == "cyclictest":
        from bench.jitter import INSTALL_HINT

        return None if shutil.which("cyclictest") else INSTALL_HINT
    return None  # everything else is ours or pip-installed: it must run


def _check_stats(st: dict[str, Any], where: str, key: str = "") -> None:
    """Real statistics; a skip only where the tool ``key`` needs is missing, with its reason."""
    if "skipped" in st:
        missing = _missing_tool(key)
        assert missing is not None, f"{where} skipped although it can run here: {st['skipped']}"
        assert st["skipped"] == missing, where
        return
    for key in STATS:
        assert _finite(st[key]), f"{where}.{key} = {st.get(key)!r}"
    assert st["n"] > 0, where
    assert st["p50"] <= st["p99"] <= st["p99_9"] <= st["max"], where


@pytest.fixture(scope="module")
def quick_report(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    from bench import cpp_floor

    # --quick times the C++ floor only if it is built: build it first (cached; about a minute
    # the first time) so that its figures are real wherever g++ is there.
    cpp_floor.ensure_built(allow_build=True)
    out = tmp_path_factory.mktemp("bench")
    path = out / "out.json"
    proc = subprocess.run(
        [sys.executable, "-m", "bench.cli", "bench", "all", "--quick", "--json", str(path),
         "--plot", str(out / "figs")],
        cwd=ROOT, env=_env(), capture_output=True, text=True, timeout=600,
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    report = json.loads(path.read_text())
    report["_figs"] = sorted(p.name for p in (out / "figs").glob("*.png"))
    report["_stdout"] = proc.stdout
    return report


def test_quick_report_has_every_section_and_figure(quick_report: dict[str, Any]) -> None:
    for section in ("latency", "jitter", "singularity", "scale", "machine"):
        assert section in quick_report
    assert quick_report["_figs"] == ["jitter.png", "latency.png", "scale.png",
                                     "singularity_tau_vs_sigma.png"]
    for word in ("latency:", "jitter:", "singularity:", "scale:"):
        assert word in quick_report["_stdout"]


def test_latency_section_structure_and_finiteness(quick_report: dict[str, Any]) -> None:
    lat = quick_report["latency"]
    assert set(lat["robots"]) >= {"artra3", "ur5", "panda"}
    for name, r in lat["robots"].items():
        impls = r["implementations"]
        assert set(impls) >= {"ours", "ours_python", *LEAN, *FIRST, "cpp_floor", "python_pin_calls"}
        assert r["ours_backend"] in ("native", "python")
        if r["ours_backend"] == "python":  # no native cycle here: ours is the reference law
            assert impls["ours_python"] == {**impls["ours"], "same_as": "ours"}
        for key, st in impls.items():
            _check_stats(st, f"latency.{name}.{key}", key)
        timed = {k for k, st in impls.items()
                 if k != "ours" and "skipped" not in st and "same_as" not in st}
        assert set(r["ratio_to_ours"]) == timed and set(LEAN) <= timed
        for key, ratio in r["ratio_to_ours"].items():
            assert all(_finite(v) and v > 0 for v in ratio.values()), (name, key)
        for alloc in r["allocations"].values():
            for field in ("one_time_bytes", "retained_bytes_per_cycle", "peak_transient_bytes"):
                assert _finite(alloc[field]), (name, field)
        assert r["allocations"]["ours"]["retained_bytes_per_cycle"] == 0  # leak-free cycle
        # Every implementation of the law computes the same torques as ours (MuJoCo included);
        # only the timed-only rows (the Pinocchio calls alone, the tight-limit variants) differ.
        agreement = r["agreement_max_abs_tau_Nm"]
        assert set(agreement) == set(impls) - {"ours", *TIMED_ONLY}, name
        for key, diff in agreement.items():
            assert _finite(diff) and diff <= 1e-6, (name, key, diff)


def test_jitter_section_compares_with_cyclictest(quick_report: dict[str, Any]) -> None:
    jit = quick_report["jitter"]
    assert set(jit["periods"]) == {"1000Hz", "4000Hz"}
    for key, p in jit["periods"].items():
        _check_stats(p["cyclictest"], f"jitter.{key}.cyclictest", "cyclictest")
        for loop in ("ours", "native_loop", "native_loop_busy_wait"):
            _check_stats(p[loop], f"jitter.{key}.{loop}")
            assert p[loop]["missed_deadlines"] >= 0
            if "skipped" not in p["cyclictest"]:
                assert p[f"ratio_{loop}_to_cyclictest"] is not None
                m = p[f"misses_{loop}_vs_cyclictest"]
                assert m["loop"] == p[loop]["missed_deadlines"]
                assert m["equal_rate_p"] is None or 0.0 < m["equal_rate_p"] <= 1.0
        assert p["native_loop_busy_wait"]["busy_wait_us"] == pytest.approx(0.2 * p["period_us"])


def test_equal_rate_p_is_the_two_sided_binomial_test() -> None:
    from bench.jitter import equal_rate_p

    assert equal_rate_p(0, 0) is None
    assert equal_rate_p(3, 3) == pytest.approx(1.0)
    assert equal_rate_p(0, 5) == pytest.approx(2 / 32)  # 0 or 5 of 5, each 1/32
    assert equal_rate_p(10, 25) == pytest.approx(equal_rate_p(25, 10))
    assert equal_rate_p(10, 25) < 0.05 < equal_rate_p(12, 20)
    # A noisy host's counts: thousands of late wake-ups (2.0 ** n overflowed past n = 1023).
    assert equal_rate_p(606, 574) == pytest.approx(0.367, abs=0.01)
    assert 0.0 <= equal_rate_p(2999, 855) < 1e-200


def test_singularity_section_keeps_our_law_finite(quick_report: dict[str, Any]) -> None:
    sing = quick_report["singularity"]
    assert set(sing["scenes"]) == {"artra3_elbow_stretched", "artra3_first_axis", "ur5_wrist"}
    for key, sc in sing["scenes"].items():
        assert set(sc["laws"]) == {"ours_JT", "ours_JT_unclamped", "ours_JT_jdamp", "J_pinv",
                                   "dls_0.01", "dls_0.2"}
        for law, r in sc["laws"].items():
            assert isinstance(r["nonfinite_count"], int)
            assert _finite(r["peak_qdot_rad_s"]), (key, law)
            assert len(r["series"]["sigma_min"]) == len(r["series"]["tau_abs_max_Nm"])
        ours = sc["laws"]["ours_JT"]
        assert ours["nonfinite_count"] == 0 and ours["diverged_at_s"] is None, key
        assert _finite(ours["peak_tau_Nm"]) and ours["peak_tau_fraction_of_limit"] <= 1.0 + 1e-9
        assert _finite(ours["sigma_min_min"])


def test_scale_section_covers_every_arm(quick_report: dict[str, Any]) -> None:
    from controller import robot_names

    rows = quick_report["scale"]["rows"]
    assert {r["robot"] for r in rows} == set(robot_names())
    assert {r["nv"] for r in rows} >= {2, 3, 6, 7, 9}
    assert {r["task_dim"] for r in rows} >= {3, 6}
    for r in rows:
        _check_stats(r["ours"], f"scale.{r['robot']}.{r['task']}")
        _check_stats(r["cpp_floor"], f"scale.{r['robot']}.{r['task']}.cpp", "cpp_floor")
    # One line per task kind, never one over both (the pose rows start at six joints).
    fit = quick_report["scale"]["fit_p50_us_vs_nv_per_task_kind"]["ours"]
    assert fit["position"]["nv"] == [2, 9] and fit["pose"]["nv"] == [6, 9]
    for kind in ("position", "pose"):
        assert _finite(fit[kind]["slope_us_per_joint"]) and _finite(fit[kind]["mean_p50_us"])
    assert fit["position"]["rows"] + fit["pose"]["rows"] == len(rows)


def test_compare_sets_two_reports_side_by_side(tmp_path: Path) -> None:
    from bench.report import compare

    a = {"latency": {"robots": {"ur5": {"implementations": {"ours": {"p50": 10.0, "p99": 20.0}}}}}}
    b = {"latency": {"robots": {"ur5": {"implementations": {"ours": {"p50": 15.0, "p99": 20.0}}}}}}
    (tmp_path / "a.json").write_text(json.dumps(a))
    (tmp_path / "b.json").write_text(json.dumps(b))
    text = compare(tmp_path / "a.json", tmp_path / "b.json")
    line = next(ln for ln in text.splitlines() if ln.startswith("latency.robots.ur5.implementations.ours.p50"))
    assert line.split()[1:] == ["10", "15", "1.50"]


def test_cyclictest_histogram_parser_counts_overflows() -> None:
    from bench.jitter import parse_cyclictest

    text = "\n".join(
        ["# /dev/cpu_dma_latency set to 0us", "# Histogram"]
        + [f"{i:06d} {c:06d}" for i, c in enumerate([0, 0, 50, 40, 5, 3])]
        + ["# Total: 000000100", "# Min Latencies: 00002", "# Avg Latencies: 00003",
           "# Max Latencies: 00950", "# Histogram Overflows: 00002"]
    )
    st = parse_cyclictest(text)
    assert st["n"] == 100 and st["overflows"] == 2
    assert st["p50"] == 2.0 and st["p99"] == 950.0 and st["max"] == 950.0


def _torques(law: Any, inputs: Any) -> np.ndarray:
    """τ of ``law`` over the whole sequence from reset (dt 0 on the first cycle) [N·m]."""
    law.reset(inputs.q[0], inputs.v[0])
    return np.array([
        np.array(law.update(inputs.q[k], inputs.v[k], inputs.wrench[k], 0.0 if k == 0 else inputs.dt))
        for k in range(len(inputs))
    ])


def _lean_laws(robot: Any, params: Any) -> dict[str, Any]:
    from bench.baselines import LeanFloatLaw, LeanFloatMujocoLaw, LeanMujocoLaw, LeanPinocchioLaw

    return {"lean_python": LeanPinocchioLaw(robot.model, params),
            "lean_python_float": LeanFloatLaw(robot.model, params),
            "lean_mujoco": LeanMujocoLaw(robot.model, params),
            "lean_mujoco_float": LeanFloatMujocoLaw(robot.model, params)}


@pytest.mark.parametrize("name", ["artra3", "ur5", "panda"])
def test_lean_baselines_match_the_controller_torques_over_a_long_sequence(name: str) -> None:
    """The benchmark's arms and task (xyz, pose, pose), every compensator mode: ≤ 1e-6 N·m."""
    from bench.baselines import mujoco_available
    from bench.common import make_controller, make_inputs, params_from_controller
    from controller import load_robot

    assert mujoco_available() is None  # MuJoCo is in the test extra: the baseline is required
    robot = load_robot(name)
    for seed, (mode, n) in enumerate((("pid", 6000), ("pd", 2000), ("conventional", 2000))):
        ctrl = make_controller(robot, mode=mode)
        inputs = make_inputs(robot.model, robot.q_home, n=n, amplitude_rad=0.1, force_n=20.0,
                             seed=100 + seed)
        ref = _torques(ctrl, inputs)
        for key, law in _lean_laws(robot, params_from_controller(ctrl)).items():
            diff = float(np.abs(_torques(law, inputs) - ref).max())
            assert diff <= 1e-6, (name, mode, key, diff)


@pytest.mark.parametrize(("name", "task"), [("artra3", "pose"), ("artra3", "xz"),
                                            ("artra3", "zx"), ("kinova", "pose")])
def test_lean_baselines_match_under_saturation_lever_arm_and_gathered_rows(name: str,
                                                                           task: str) -> None:
    """Limits low enough to clip (the anti-windup path), a pose task whose sensor is not the
    control frame (the moment's lever arm: artra3), rows no slice gives (xz, zx), continuous
    joints (kinova: nq 9, nv 6)."""
    from bench.common import make_controller, make_inputs, params_from_controller
    from controller import load_robot

    robot = load_robot(name)
    if task == "pose":
        assert name != "artra3" or robot.sensor_frame_id != robot.frame_id  # the lever arm
    inputs = make_inputs(robot.model, robot.q_home, n=1500, amplitude_rad=0.1, force_n=20.0,
                         seed=7)
    free = _torques(make_controller(robot, task), inputs)
    tight = np.maximum(0.5 * np.abs(free).max(axis=0), 1e-3)  # [N·m] half the peak demand
    ctrl = make_controller(robot, task, torque_limit=tight)
    ref = _torques(ctrl, inputs)
    assert np.mean(np.any(np.abs(ref) >= tight - 1e-12, axis=1)) > 0.1  # it does clip
    for key, law in _lean_laws(robot, params_from_controller(ctrl)).items():
        diff = float(np.abs(_torques(law, inputs) - ref).max())
        assert diff <= 1e-6, (name, task, key, diff)


def test_first_attempt_baselines_still_match_the_controller_torques() -> None:
    from bench.baselines import MujocoLaw, NaivePinocchioLaw
    from bench.common import make_controller, make_inputs, params_from_controller
    from controller import load_robot

    for name in ("artra3", "kinova"):  # kinova: continuous joints (nq = 9, nv = 6), pose task
        robot = load_robot(name)
        ctrl = make_controller(robot)
        params = params_from_controller(ctrl)
        inputs = make_inputs(robot.model, robot.q_home, n=300)
        ref = _torques(ctrl, inputs)
        for law in (NaivePinocchioLaw(robot.model, params), MujocoLaw(robot.model, params)):
            np.testing.assert_allclose(_torques(law, inputs), ref, atol=1e-6)


def test_cpp_floor_matches_the_controller_torques() -> None:
    from bench import cpp_floor
    from bench.common import Skipped, make_controller, make_inputs, params_from_controller
    from controller import load_robot

    exe = cpp_floor.ensure_built(allow_build=True)  # about a minute the first time, then cached
    if isinstance(exe, Skipped):
        pytest.skip(exe.reason)
    for name in ("artra3", "ur5"):
        robot = load_robot(name)
        ctrl = make_controller(robot)
        inputs = make_inputs(robot.model, robot.q_home, n=300)
        tau_cpp = cpp_floor.run(exe, robot.model, params_from_controller(ctrl), inputs, "check")["tau"]
        ctrl.reset(inputs.q[0], inputs.v[0])
        for k in range(len(inputs)):
            tau = ctrl.update(inputs.q[k], inputs.v[k], inputs.wrench[k], 0.0 if k == 0 else inputs.dt)
            np.testing.assert_allclose(tau_cpp[k], tau, atol=1e-9)
