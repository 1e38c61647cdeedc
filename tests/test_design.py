"""Design with guarantees: conditions against hand computations, the bound against direct RNEA and runs,
the describing-function prediction against a simulation of the loop it models, and the command."""

from __future__ import annotations

import json

import numpy as np
import pytest

from sensorless_ctrl.cli import main
from sensorless_ctrl.design.bound import Uncertainty, bound_along, perturbation_series
from sensorless_ctrl.design.chattering import DriveModel, predict
from sensorless_ctrl.design.conditions import (
    design_gains,
    levant_tolerance,
    margins,
    moreno_osorio_b,
    moreno_osorio_tolerance,
)
from sensorless_ctrl.design.core import design_scenario
from sensorless_ctrl.design.measure import measured_perturbation
from sensorless_ctrl.errors import InvalidParameterError
from sensorless_ctrl.scenario import PAPER_SCENARIO_DIR, load_scenario

CIRCLE = PAPER_SCENARIO_DIR / "gentle_circle_super_twisting.toml"


def test_the_conditions_agree_with_the_hand_computation():
    # k1 = 2, k2 = 10. Moreno-Osorio: 10 = 3 C + C²/2  ->  C² + 6 C - 20 = 0  ->  C = -3 + √29.
    assert moreno_osorio_tolerance(2.0, 10.0)[0] == pytest.approx(-3.0 + np.sqrt(29.0), rel=1e-12)
    assert moreno_osorio_b(2.0, -3.0 + np.sqrt(29.0))[0] == pytest.approx(10.0, rel=1e-12)
    # Levant, unit gain: 4 = 4 C (10 + C) / (10 - C)  ->  4 C² + 44 C - 40 = 0  ->  C = (-44 + √2576) / 8.
    assert levant_tolerance(2.0, 10.0)[0] == pytest.approx((-44.0 + np.sqrt(2576.0)) / 8.0, rel=1e-12)
    # a gain range below 1 tolerates less; the designed gains meet Moreno-Osorio with the margin asked
    assert levant_tolerance(2.0, 10.0, 0.8, 1.2)[0] < levant_tolerance(2.0, 10.0)[0]
    g = design_gains([1.0, 50.0], margin=1.5)
    assert margins(g.a, g.b, [1.0, 50.0])["moreno_osorio"] == pytest.approx([1.5, 1.5], rel=1e-12)
    with pytest.raises(InvalidParameterError):
        design_gains([1.0, -1.0])


def _sta(k1: float, k2: float, rate, T: float = 6.0, dt: float = 1e-5, x1: float = 0.5):
    """The perturbed algorithm ẋ1 = −k1 √|x1| sign x1 + x2, ẋ2 = −k2 sign x1 + δ̇ (δ̇ = rate(t, x1)), by Euler."""
    x2 = 0.0
    out = np.empty(int(T / dt))
    for i in range(len(out)):
        t = i * dt
        s = np.sign(x1)
        x1, x2 = x1 + dt * (-k1 * np.sqrt(abs(x1)) * s + x2), x2 + dt * (-k2 * s + rate(t, x1))
        out[i] = x1
    return out


def test_a_double_integrator_converges_inside_the_condition_and_not_where_k2_is_below_the_slope():
    C = 2.0
    g = design_gains([C], margin=1.2)
    inside = _sta(float(g.a[0]), float(g.b[0]), lambda t, x1: C * np.cos(3.0 * t))
    assert np.abs(inside[-50_000:]).max() < 1e-3  # converged and held under a slope of C
    # k2 < C: a perturbation of slope C sign(x1) defeats the integral term (the condition is not idle)
    outside = _sta(4.0, 0.8 * C, lambda t, x1: C * np.sign(x1))
    assert np.abs(outside[-50_000:]).max() > 0.1


@pytest.fixture(scope="module")
def circle():
    scenario = load_scenario(CIRCLE).with_overrides({"duration_s": 4.0})
    return scenario, scenario.build()


def test_the_bound_is_the_maximum_over_the_box_of_the_direct_rnea(circle):
    """Affine in the uncertainty: random points of the box stay under it, and a vertex reaches it."""
    import pinocchio as pin

    _, built = circle
    laws, base = built.controller.robot, built.robot.with_payload(0.0)
    t = np.linspace(0.5, 3.5, 7)
    ref = built.reference.sample(t)
    unc = Uncertainty(0.1, 1.0, np.zeros(base.nv), np.zeros(base.nv))
    bound = bound_along(laws, base, t, ref.q, ref.v, ref.a, unc, safety=1.0)
    rng = np.random.default_rng(3)
    ldata = laws.model.createData()

    def rho(f, m, k):
        p = base.perturbed(f).with_payload(m)
        M = pin.crba(laws.model, ldata, ref.q[k])
        M = np.triu(M) + np.triu(M, 1).T
        diff = pin.rnea(laws.model, ldata, ref.q[k], ref.v[k], ref.a[k]) - pin.rnea(
            p.model, p.model.createData(), ref.q[k], ref.v[k], ref.a[k]
        )
        return np.linalg.solve(M, diff)

    for k in range(len(t)):
        for _ in range(5):
            x = rho(1.0 + rng.uniform(-0.1, 0.1, base.nv), rng.uniform(0.0, 1.0), k)
            assert np.all(np.abs(x) <= bound.rho[k] * (1 + 1e-9))
        vertices = [
            np.abs(rho(1.0 + 0.1 * np.array(s), m, k))
            for s in np.array(np.meshgrid(*[[-1, 1]] * base.nv)).reshape(base.nv, -1).T
            for m in (0.0, 1.0)
        ]
        np.testing.assert_allclose(np.max(vertices, axis=0), bound.rho[k], rtol=1e-9, atol=1e-12)
    rho0, *_ = perturbation_series(laws, base, ref.q, ref.v, ref.a)
    np.testing.assert_allclose(rho0, 0.0, atol=1e-9)  # the laws' model is the plant's at factors 1


def test_the_bound_and_the_gains_move_with_the_uncertainty(circle):
    scenario, built = circle
    narrow = design_scenario(scenario, built=built)
    wide = design_scenario(scenario, built=built, mass_spread=0.2)
    heavy_s = scenario.with_overrides({"plant.payload.masses_kg": [0.0, 2.0, 0.5]})
    heavy = design_scenario(heavy_s)
    assert np.all(wide.bound.rate_max > narrow.bound.rate_max)
    assert np.all(wide.designed.b > narrow.designed.b) and np.all(wide.designed.a > narrow.designed.a)
    assert np.all(heavy.bound.rho_max > narrow.bound.rho_max) and np.all(heavy.bound.jump_max > narrow.bound.jump_max)
    # L follows the continuous part of the bound (the mass errors), above its floor of 5 rad/s²
    assert np.all(wide.acceleration > narrow.acceleration)
    assert np.all(wide.designed_L >= narrow.designed_L) and np.any(wide.designed_L > narrow.designed_L)
    assert np.all(narrow.designed_L >= 5.0)
    np.testing.assert_allclose(heavy.acceleration, narrow.acceleration)  # not the payload picked up later (a jump)
    # the scenario's own gains: their margin falls as the bound grows
    assert np.all(wide.margins_given["moreno_osorio"] < narrow.margins_given["moreno_osorio"])
    with pytest.raises(InvalidParameterError, match="mass_spread"):
        design_scenario(scenario, built=built, mass_spread=0.01)  # narrower than the plant's own factors


def test_runs_drawn_in_the_box_stay_under_the_bound(circle):
    """The Monte Carlo check: in every run the measured ρ and ρ̇ (away from the jumps) stay under the bound."""
    scenario, _ = circle
    design = design_scenario(scenario)
    rng = np.random.default_rng(11)
    for _ in range(3):
        factors = (1.0 + 0.1 * rng.uniform(-1, 1, 5)).round(4).tolist()
        run_s = scenario.with_overrides({"plant.mass_factors": factors, "seed": int(rng.integers(1000))})
        built = run_s.build()
        result = run_s.run()
        base = built.robot.with_payload(0.0).with_armature(built.plant.robot.model.armature)
        _, rho, rate = measured_perturbation(built.controller.robot, base, result, design.bound.uncertainty.jumps_s)
        assert np.all(np.abs(rho).max(axis=0) <= design.bound.rho_max)
        assert np.all(np.abs(rate).max(axis=0) <= design.bound.rate_max)


def _loop(a: float, b: float, c: float, T: float, Ts: float = 1e-4, d: int = 0, duration: float = 1.5):
    """The loop the prediction models, simulated: ë = −G_a(s) (v + c ė) with the law sampled every Ts, its
    σ from the backward difference of e (the differentiator's linear zone), G_a a first-order lag."""
    m = 10
    h = Ts / m
    e, de, tau = 1e-3, 0.0, 0.0
    w = 0.0
    e_prev = e
    line = [0.0] * d
    es = []
    for _ in range(int(duration / Ts)):
        de_hat = (e - e_prev) / Ts
        e_prev = e
        s = c * e + de_hat
        v = a * np.sqrt(abs(s)) * np.sign(s) + w
        w += Ts * b * np.sign(s)
        line.append(v + c * de_hat)
        u = line.pop(0)
        for _ in range(m):
            tau += h * (u - tau) / T
            de += h * (-tau)
            e += h * de
        es.append(e)
    return np.asarray(es)


def test_the_harmonic_balance_predicts_the_simulated_loop():
    from sensorless_ctrl.metrics import high_frequency

    a, b, c, bw = 40.0, 150.0, 5.0, 50.0
    T = 1.0 / (2 * np.pi * bw)
    e = _loop(a, b, c, T)[-5000:]
    hf = high_frequency(e[:, None], 1e-4)[1000:, 0]
    amplitude = np.sqrt(2.0 * np.mean(hf * hf))
    crossings = np.sum(hf[1:] * hf[:-1] < 0) / (2 * len(hf) * 1e-4)
    p = predict(a, b, c, DriveModel(1e-4, time_constant_s=T))
    assert p.error_amplitude_rad == pytest.approx(amplitude, rel=0.3)
    assert p.frequency_hz == pytest.approx(crossings, rel=0.2)
    slower = predict(a, b, c, DriveModel(1e-4, time_constant_s=T, delay_samples=5))
    assert slower.error_amplitude_rad > p.error_amplitude_rad and slower.frequency_hz < p.frequency_hz


def test_design_command_writes_its_outputs_and_its_scenario_runs(tmp_path, capsys):
    out = tmp_path / "design"
    assert main(["design", str(CIRCLE), "--out", str(out), "--quiet", "--bandwidths", "20,100"]) == 0
    text = capsys.readouterr().out
    assert "margin MO" in text and "20 Hz, delay 0" in text
    data = json.loads((out / "design.json").read_text())
    assert len(data["designed"]["b"]) == 5 and data["bound"]["safety"] == 1.2
    assert [c["bandwidth_hz"] for c in data["chattering_scan"]["cells"]] == [20.0, 100.0]
    assert (out / "figures" / "bound.png").stat().st_size > 10_000 and (out / "figures" / "chattering.png").is_file()
    designed = load_scenario(out / "designed.toml")
    assert designed.spec.controller.params["b"] == pytest.approx(data["designed"]["b"], rel=1e-6)
    assert main(["design", str(CIRCLE), "--out", str(out), "--quiet"]) == 2  # exists: refused
    assert main(["design", str(CIRCLE), "--out", str(tmp_path / "x"), "--delays", "-1", "--no-scan"]) == 2
    assert "--delays" in capsys.readouterr().err
    do_ctc = PAPER_SCENARIO_DIR / "gentle_circle_do_ctc.toml"
    assert main(["design", str(do_ctc), "--out", str(tmp_path / "y"), "--no-scan"]) == 2
    assert "not super-twisting" in capsys.readouterr().err and not (tmp_path / "y").exists()
