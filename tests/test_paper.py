"""The paper's experiment (Fig. 6) reproduces the qualitative result, and its CLI works."""

import json

import numpy as np
import pytest

from bench.cli import main
from bench.paper import Experiment, ideal_response


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo")
    code = main(["demo", "--json", str(out / "demo.json"), "--plot", str(out / "fig6.png")])
    return code, json.loads((out / "demo.json").read_text()), out


def test_demo_writes_json_with_every_case_and_a_plot(demo):
    code, data, out = demo
    assert code == 0
    cases = data["cases"]
    assert {(c["mode"], c["zeta"]) for c in cases} == {
        (m, z) for m in ("conventional", "pd", "pid") for z in (0.4, 0.1)
    }
    for c in cases:
        assert set(c) >= {"mode", "zeta", "peak_error_m", "steady_state_error_m",
                          "settling_time_s", "stable"}
        assert c["stable"] is True
        assert np.isfinite(c["peak_error_m"]) and np.isfinite(c["steady_state_error_m"])
    assert (out / "fig6.png").stat().st_size > 10_000


@pytest.mark.parametrize("zeta", [0.4, 0.1])
def test_compensators_reproduce_the_papers_qualitative_result(demo, zeta):
    by_mode = {c["mode"]: c for c in demo[1]["cases"] if c["zeta"] == zeta}
    conv, pd, pid = by_mode["conventional"], by_mode["pd"], by_mode["pid"]
    assert pd["peak_error_m"] < conv["peak_error_m"]
    assert pid["peak_error_m"] < conv["peak_error_m"]
    assert pd["steady_state_error_m"] < conv["steady_state_error_m"]
    assert pid["steady_state_error_m"] < 0.05 * conv["steady_state_error_m"]


def test_ideal_response_settles_at_the_static_deflection():
    exp = Experiment()
    t = np.linspace(0, 30, 3001)
    z = ideal_response(exp, 0.4, t)
    k_o = exp.impedance(0.4).stiffness[1]
    assert z[-1] == pytest.approx(-exp.load_kg * 9.81 / k_o, rel=1e-4)
    assert np.all(z[t < exp.t_load] == 0.0)
