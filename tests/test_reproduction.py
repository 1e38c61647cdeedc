"""The reproduction study: the paper's geometry, intervals, and the study end to end at reduced size."""

import csv
import json
import re

import numpy as np
import pinocchio as pin
import pytest
from scipy.stats import binomtest

from sensorless_ctrl.errors import InvalidParameterError
from sensorless_ctrl.references.unwind import Unwinding, unwind_joint
from sensorless_ctrl.reproduction import PAPER_TABLE4, StudyConfig, base_scenario, run_study
from sensorless_ctrl.stats import clopper_pearson_interval, wilson_interval

# ----------------------------------------------------------------- unwinding


def test_unwinding_of_a_ramp_matches_the_closed_form_outside_its_window_and_respects_the_limits():
    dt = 0.005
    t = np.arange(0, 10 + dt / 2, dt)
    theta = -0.3 + 0.63 * t  # crosses +π near t = 5.46 s
    out, made = unwind_joint(t, theta, -np.pi + 0.05, np.pi - 0.05, 3.67, 8.7, Unwinding(), "j1")
    assert len(made) == 1 and made[0]["direction"] == 1.0
    center, width = made[0]["center_s"], made[0]["duration_s"]
    assert abs(center - (np.pi + 0.3) / 0.63) < dt
    before, after = t < center - width / 2, t > center + width / 2
    np.testing.assert_allclose(out[before], theta[before], atol=1e-12)
    np.testing.assert_allclose(out[after], theta[after] - 2 * np.pi, atol=1e-12)
    assert out.min() >= -np.pi + 0.05 and out.max() <= np.pi - 0.05
    v = np.gradient(out, dt)
    a = np.gradient(v, dt)
    assert np.abs(v).max() <= 0.95 * 3.67 + 1e-3
    assert np.abs(a).max() <= 0.95 * 8.7 + 0.05
    # The shortest duration: 0.05 s less would break a limit (speed, on this ramp).
    s = np.clip((t - center) / (width - 0.05) + 0.5, 0, 1)
    v_short = 0.63 - 2 * np.pi * (30 * s**2 - 60 * s**3 + 30 * s**4) / (width - 0.05)
    assert np.abs(v_short).max() > 0.95 * 3.67


def test_unwinding_that_cannot_fit_the_limits_says_so():
    t = np.arange(0, 4.0, 0.005)
    with pytest.raises(InvalidParameterError, match="unwinding of j1"):
        unwind_joint(t, 3.0 * t - 1.0, -np.pi, np.pi, 3.67, 8.7, Unwinding(max_duration_s=2.0), "j1")


@pytest.fixture(scope="module")
def circle_reference():
    return base_scenario("circle", "super_twisting+levant").build().reference


def test_paper_circle_turns_joint_1_a_full_revolution_inside_its_limits(circle_reference):
    ref = circle_reference
    robot = ref.robot
    (unw,) = ref.unwindings
    assert 4.5 <= unw["center_s"] <= 5.5  # the paper: J1 "changes from 180° to −180°" around 5 s
    feas = ref.feasibility()
    assert feas.ok
    t = np.arange(0, 10.0, 0.01)
    theta, _, _ = ref.coordinates(t)
    turned = np.unwrap(np.arctan2(*ref.tool_position(t)[:, 1::-1].T))  # the tool's azimuth, unwrapped
    assert turned.max() - turned.min() > 1.8 * np.pi  # the path encloses the base axis
    # Outside the unwinding the tool is on the path (forward kinematics against the path).
    outside = np.abs(t - unw["center_s"]) > unw["duration_s"] / 2 + 0.05
    data = robot.model.createData()
    for k in np.flatnonzero(outside)[::50]:
        q = robot.from_coordinates(theta[k])
        pin.framesForwardKinematics(robot.model, data, q)
        p = data.oMf[robot.tool_frame_id].translation
        np.testing.assert_allclose(p, ref.tool_position(t[k : k + 1])[0], atol=1e-6)


def test_moving_wrist_roll_follows_sin_phi():
    ref = base_scenario("rose", "super_twisting+levant").build().reference
    t = np.arange(0, 10.0, 0.01)
    theta, _, _ = ref.coordinates(t)
    phi, _, _ = ref.time_law(t)
    np.testing.assert_allclose(theta[:, 4], np.sin(phi), atol=1e-6)


# ------------------------------------------------------------------ intervals


@pytest.mark.parametrize(("k", "n"), [(0, 10), (3, 10), (87, 200), (200, 200), (1, 1)])
def test_wilson_interval_against_scipy_and_clopper_pearson(k, n):
    ref = binomtest(k, n).proportion_ci(0.95, method="wilson")
    np.testing.assert_allclose(wilson_interval(k, n), (ref.low, ref.high), atol=1e-12)
    exact = binomtest(k, n).proportion_ci(0.95, method="exact")
    np.testing.assert_allclose(clopper_pearson_interval(k, n), (exact.low, exact.high), atol=1e-9)
    lo, hi = wilson_interval(k, n)
    cl, ch = clopper_pearson_interval(k, n)
    assert lo <= k / n <= hi and cl <= k / n <= ch
    if n >= 100:
        assert abs(lo - cl) < 0.03 and abs(hi - ch) < 0.03


# --------------------------------------------------------------- end to end

TINY = StudyConfig(
    quick=True,
    n_monte_carlo=3,
    n_sensitivity=2,
    duration_s=3.0,
    failure_duration_s=1.0,
    noise_levels=(1e-4,),
    offset_scales=(1.0,),
    map_noise=(1e-4,),
    map_L_factors=(1.0,),
)


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    out = tmp_path_factory.mktemp("study") / "out"
    result = run_study(out, TINY, workers=1, show_progress=False)
    return out, result


def _worst_convergence(rec, band):
    env, t = np.asarray(rec["envelope"]), np.asarray(rec["envelope_t"])
    outside = (env > band).any(axis=1)
    if not outside.any():
        return t[0]
    return np.inf if outside[-1] else t[np.flatnonzero(outside)[-1]]


@pytest.mark.slow
def test_study_writes_every_output_and_its_calibration_fits_the_baseline(study):
    out, _ = study
    for name in ("report.md", "calibration.json", "prediction.csv", "verdicts.json", "sensitivity.csv"):
        assert (out / name).is_file()
    assert any((out / "figures").glob("*.png"))
    assert not out.with_name(f".{out.name}.partial").exists()
    cal = json.loads((out / "calibration.json").read_text())
    best = cal["hypotheses"][cal["best"]]
    # Offsets stay inside the joint limits.
    low, high = (np.asarray(b) for b in cal["offset_bounds_rad"])
    off = np.asarray(cal["offsets_rad"])
    assert np.all(off >= low - 1e-12) and np.all(off <= high + 1e-12)
    # The best reading reproduces the calibration data it was fitted to, on joints not held at a limit.
    free = ~np.asarray(best["offset_at_limit"])
    np.testing.assert_allclose(
        np.asarray(best["fitted_do_ctc"])[free], np.asarray(PAPER_TABLE4["do_ctc+velocity_sensor"])[free], rtol=0.02
    )
    with open(out / "prediction.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert list(rows[0]) == ["joint", "paper_do_ctc", "fitted_do_ctc", "paper_sta", "predicted_sta", "rel_error_sta"]
    # The CSV is calibration.json's best reading written to six significant digits: each cell
    # agrees with the stored value to half a unit of its sixth digit (5e-6 relative at most), and
    # the relative error recomputed from the rounded cells agrees within what their rounding allows.
    digits = 5e-6
    for j, row in enumerate(rows):
        for column, stored in (
            ("fitted_do_ctc", best["fitted_do_ctc"][j]),
            ("predicted_sta", best["predicted_sta"][j]),
            ("rel_error_sta", best["rel_error_sta"][j]),
            ("paper_sta", PAPER_TABLE4["super_twisting+levant"][j]),
            ("paper_do_ctc", PAPER_TABLE4["do_ctc+velocity_sensor"][j]),
        ):
            assert float(row[column]) == pytest.approx(stored, rel=digits, abs=1e-300), (column, j)
        pred, paper = float(row["predicted_sta"]), float(row["paper_sta"])
        # r = pred/paper - 1: rounding pred and paper by e1, e2 moves r by (pred/paper)(e1 - e2) to first order.
        rounding = 2 * digits * abs(pred / paper) + digits * abs(float(row["rel_error_sta"])) + 1e-12
        assert abs(float(row["rel_error_sta"]) - (pred - paper) / paper) <= rounding


@pytest.mark.slow
def test_verdict_fractions_recomputed_from_the_stored_runs(study):
    out, _ = study
    band = json.loads((out / "calibration.json").read_text())["band_rad"]
    records = [json.loads(p.read_text()) for p in (out / "runs").glob("*.json")]
    mc = [r for r in records if r["group"] == "montecarlo"]
    assert len(mc) == 4 * TINY.n_monte_carlo
    verdicts = json.loads((out / "verdicts.json").read_text())
    for v in verdicts:
        pairs = {}
        for r in mc:
            if r["path"] == v["path"]:
                pairs.setdefault(r["info"]["index"], {})[r["label"]] = r
        outcomes = []
        for pair in pairs.values():
            s, d = pair["super_twisting+levant"], pair["do_ctc+velocity_sensor"]
            ms, md = s["metrics"], d["metrics"]
            if v["claim"] == "lower_iae_4_of_5":
                outcomes.append(sum(a < b for a, b in zip(ms["iae"], md["iae"])) >= 4)
            elif v["claim"] == "converges_first":
                outcomes.append(_worst_convergence(s, band) < _worst_convergence(d, band))
            elif v["claim"] == "converges_by_1_25s":
                outcomes.append(_worst_convergence(s, band) <= 1.5)
            elif v["claim"] == "do_ctc_about_2s":
                outcomes.append(1.5 <= _worst_convergence(d, band) <= 2.5)
            elif v["claim"] == "lower_effort":
                outcomes.append(sum(ms["effort"]) < sum(md["effort"]))
            elif v["claim"] == "steady_state_4_of_5":
                outcomes.append(sum(a < b for a, b in zip(ms["rms_after"], md["rms_after"])) >= 4)
            elif v["claim"] == "estimation_converges":
                outcomes.append(max(ms["rms_est_q_after"]) <= 5 * 1e-4)
        assert v["n"] == len(outcomes)
        assert v["fraction"] == pytest.approx(np.mean(outcomes))
        exact = binomtest(int(sum(outcomes)), len(outcomes)).proportion_ci(0.95, method="wilson")
        assert (v["ci_low"], v["ci_high"]) == pytest.approx((exact.low, exact.high))


@pytest.mark.slow
def test_report_numbers_come_from_the_computed_results(study):
    out, _ = study
    text = (out / "report.md").read_text()
    with open(out / "prediction.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    for row in rows:
        line = next(ln for ln in text.splitlines() if ln.startswith(f"| J{row['joint']} |"))
        cells = [c.strip() for c in line.strip("|").split("|")]
        assert float(cells[3]) == pytest.approx(float(row["paper_sta"]), abs=5e-5)
        assert float(cells[4]) == pytest.approx(float(row["predicted_sta"]), abs=5e-5)
    verdicts = json.loads((out / "verdicts.json").read_text())
    table = [
        ln
        for ln in text.split("## 3.")[1].split("## 4.")[0].splitlines()
        if ln.startswith("| circle") or ln.startswith("| rose")
    ]
    assert len(table) == len(verdicts)
    for line, v in zip(table, verdicts):
        pct = [int(x) for x in re.findall(r"(\d+) %", line.split("**")[-1])]
        assert pct[0] == round(100 * v["fraction"])
        assert pct[1:3] == [round(100 * v["ci_low"]), round(100 * v["ci_high"])]
        assert f"**{v['verdict']}**" in line
    failures = json.loads((out / "failures.json").read_text())
    for v in failures["variants"]:
        if v["diverged"]:
            assert f"diverged at {v['diverged_at_s']:.3f} s" in text
    cal = json.loads((out / "calibration.json").read_text())
    assert f"**{cal['band_rad'] * 1e3:.3g} mrad**" in text


def test_study_refuses_an_existing_folder_and_bad_workers(tmp_path):
    with pytest.raises(InvalidParameterError, match="does not exist yet"):
        run_study(tmp_path, TINY, workers=1)
    with pytest.raises(InvalidParameterError, match="workers"):
        run_study(tmp_path / "new", TINY, workers=0)


def test_observer_poles_along_the_study_rose_span_the_documented_range():
    """docs/reproduction.md and do_ctc.py state 24 to 268 rad/s: the eigenvalues of K M̂(q)⁻¹ along the rose."""
    built = base_scenario("rose", "do_ctc+velocity_sensor").build()
    ctl, model = built.controller, built.controller.model
    data = model.model.createData()
    samples = built.reference.sample(np.arange(0, 10, 0.05))
    poles = []
    for q in samples.q:
        M = pin.crba(model.model, data, q)
        M = np.triu(M) + np.triu(M, 1).T
        poles.append(np.linalg.eigvals(np.diag(ctl.K) @ np.linalg.inv(M)).real)
    assert 23.5 < np.min(poles) < 24.5 and 267.5 < np.max(poles) < 268.5
