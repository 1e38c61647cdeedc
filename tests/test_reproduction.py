"""The reproduction study: the paper's geometry, intervals, and the study end to end at reduced size."""

import csv
import json
import math
import re

import numpy as np
import pinocchio as pin
import pytest
from scipy.stats import binomtest

from sensorless_ctrl.errors import InvalidParameterError, OutputExistsError
from sensorless_ctrl.references.unwind import Unwinding, unwind_joint
from sensorless_ctrl.stats import clopper_pearson_interval, f_quantile, latin_hypercube, wilson_interval
from sensorless_ctrl.study import PAPER_TABLE4, StudyConfig, base_scenario, run_study
from sensorless_ctrl.study.claims import CLAIMS, PAPER_CLAIMS
from tests.conftest import shared_output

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


@pytest.mark.parametrize(("n", "d", "seed"), [(1, 1, 0), (7, 3, 5), (64, 10, 42), (455, 10, 2024), (6, 1, 5)])
def test_latin_hypercube_is_scipys_bit_for_bit(n, d, seed):
    from scipy.stats import qmc

    ours = latin_hypercube(n, d, np.random.default_rng(seed))
    theirs = qmc.LatinHypercube(d=d, rng=np.random.default_rng(seed)).random(n)
    legacy = qmc.LatinHypercube(d=d, seed=np.random.default_rng(seed)).random(n)  # as the sweeps called it
    assert np.array_equal(theirs, legacy)
    assert ours.shape == (n, d) and np.array_equal(ours, theirs)
    strata = np.sort(np.floor(ours * n).astype(int), axis=0)  # one point in every stratum of every axis
    assert np.array_equal(strata, np.tile(np.arange(n)[:, None], (1, d)))
    with pytest.raises(InvalidParameterError):
        latin_hypercube(0, d, np.random.default_rng(seed))


@pytest.mark.parametrize(("q", "dfn", "dfd"), [(0.95, 2, 1), (0.95, 2, 3), (0.5, 3, 10), (0.99, 2, 200)])
def test_f_quantile_and_the_normal_quantile_are_scipy_stats_bit_for_bit(q, dfn, dfd):
    from scipy.stats import f, norm

    assert f_quantile(q, dfn, dfd) == float(f.ppf(q, dfn, dfd))
    z = float(norm.ppf(0.5 + q / 2))
    p = 0.3
    center = (p + z * z / 20) / (1 + z * z / 10)
    half = z * math.sqrt(p * (1 - p) / 10 + z * z / 400) / (1 + z * z / 10)
    assert wilson_interval(3, 10, q) == (center - half, center + half)
    with pytest.raises(InvalidParameterError):
        f_quantile(1.0, dfn, dfd)


# --------------------------------------------------------------- end to end

#: The smallest study that exercises every stage (3.2 s runs: every claim can be judged, chattering measured).
TINY = StudyConfig(
    quick=True,
    n_monte_carlo=3,
    n_prior=2,
    n_region=2,
    n_sensitivity=1,
    duration_s=3.2,  # 3 s for the claims, and a window after them for the chattering
    failure_duration_s=1.0,
    id_noise=(0.0, 1e-5, 1e-4),
    id_scales=(1.0, 10.0),
    id_seeds=2,
    region_noise=(1e-5, 1e-4),
    region_bands=(1e-3, 5e-3),
    offset_scales=(1.0,),
    n_spread=1,
    map_noise=(1e-4,),
    map_L_factors=(1.0,),
    n_actuator=1,
    actuator_bandwidths_hz=(0.0, 50.0),
    actuator_delays=(0, 2),
    actuator_cells="extremes",  # the ideal cell and (50 Hz, 2 samples): one library, the bench's
    flex_stiffness_nm_rad=(float("inf"), 1e4),
)


@pytest.fixture(scope="module")
def study():
    """The TINY study's folder, built once per session whichever worker asks first (the tests only read it)."""
    return shared_output("study", lambda out: run_study(out, TINY, workers=1, show_progress=False))


def _worst_convergence(rec, band):
    env, t = np.asarray(rec["envelope"]), np.asarray(rec["envelope_t"])
    outside = (env > band).any(axis=1)
    if not outside.any():
        return t[0]
    return np.inf if outside[-1] else t[np.flatnonzero(outside)[-1]]


@pytest.mark.slow
def test_study_writes_every_output_and_its_calibration_fits_the_baseline(study):
    out = study
    for name in (
        "report.md",
        "calibration.json",
        "prediction.csv",
        "verdicts.json",
        "sensitivity.csv",
        "identification.json",
        "region.json",
        "figures/identification.png",
        "figures/region_map.png",
    ):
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


def _outcomes_from_records(records, path, band):
    """Each claim's outcomes recomputed from the stored records, independently of the study's code."""
    pairs = {}
    for r in records:
        if r["path"] == path:
            pairs.setdefault(r["info"]["index"], {})[r["label"]] = r
    out = {}
    for pair in pairs.values():
        s, d = pair["super_twisting+levant"], pair["do_ctc+velocity_sensor"]
        ms, md = s["metrics"], d["metrics"]
        noise = s["info"].get("noise_amplitude", 1e-4)
        got = {
            "lower_iae_4_of_5": sum(a < b for a, b in zip(ms["iae"], md["iae"])) >= 4,
            "converges_first": _worst_convergence(s, band) < _worst_convergence(d, band),
            "converges_by_1_25s": _worst_convergence(s, band) <= 1.5,
            "do_ctc_about_2s": 1.5 <= _worst_convergence(d, band) <= 2.5,
            "lower_effort": sum(ms["effort"]) < sum(md["effort"]),
            "steady_state_4_of_5": sum(a < b for a, b in zip(ms["rms_after"], md["rms_after"])) >= 4,
            "estimation_converges": max(ms["rms_est_q_after"]) <= 5 * noise,
        }
        got["all_paper_claims"] = all(got[c] for c in PAPER_CLAIMS)
        for claim, value in got.items():
            out.setdefault(claim, []).append(value)
    return out


def _assert_verdict(v, outcomes):
    assert v["n"] == len(outcomes)
    assert v["fraction"] == pytest.approx(np.mean(outcomes))
    exact = binomtest(int(sum(outcomes)), len(outcomes)).proportion_ci(0.95, method="wilson")
    assert (v["ci_low"], v["ci_high"]) == pytest.approx((exact.low, exact.high))
    word = "holds" if exact.low >= 0.5 else ("does not hold" if exact.high <= 0.5 else "undecided")
    assert v["verdict"] == word


def _records(out):
    return [json.loads(p.read_text()) for p in (out / "records").glob("*.json")]


@pytest.mark.slow
def test_verdict_fractions_recomputed_from_the_stored_runs(study):
    out = study
    stored = json.loads((out / "verdicts.json").read_text())
    band = stored["band_rad"]
    records = _records(out)
    for group, key, n in (("montecarlo", "identified", TINY.n_monte_carlo), ("prior", "prior", TINY.n_prior)):
        mc = [r for r in records if r["group"] == group]
        assert len(mc) == 4 * n
        verdicts = stored[key]["verdicts"]
        assert {v["claim"] for v in verdicts} == {*PAPER_CLAIMS, "steady_state_4_of_5", "all_paper_claims"}
        for v in verdicts:
            _assert_verdict(v, _outcomes_from_records(mc, v["path"], band)[v["claim"]])


@pytest.mark.slow
def test_the_identified_conditions_draw_the_monte_carlo_and_the_map_is_recomputed_from_its_runs(study):
    out = study
    ident = json.loads((out / "identification.json").read_text())
    point = ident["identified"]
    records = _records(out)
    mc = [r for r in records if r["group"] == "montecarlo"]
    lo, hi = point["noise_range_rad"]
    slo, shi = point["offset_scale_range"]
    drawn = json.loads((out / "verdicts.json").read_text())["identified"]["drawn"]
    assert drawn == {"noise_rad": [lo, hi], "offset_scale": [slo, shi]}  # verdicts.json records its conditions
    for r in mc:  # the Monte Carlo draws the noise bound and the offset scale inside the identified region
        assert lo * (1 - 1e-12) <= r["info"]["noise_amplitude"] <= hi * (1 + 1e-12)
        assert slo * (1 - 1e-12) <= r["info"]["offset_scale"] <= shi * (1 + 1e-12)
    region = json.loads((out / "region.json").read_text())
    assert len(region["cells"]) == len(TINY.region_noise) * len(TINY.region_bands) * 2 * (len(CLAIMS) + 1)
    for cell in region["cells"]:
        recs = [r for r in records if r["group"] == f"region:noise={cell['noise_rad']:g}"]
        assert all(r["info"]["noise_amplitude"] == cell["noise_rad"] for r in recs)
        _assert_verdict(cell, _outcomes_from_records(recs, cell["path"], cell["band_rad"])[cell["claim"]])
    holds_together = [c for c in region["cells"] if c["claim"] == "all_paper_claims" and c["verdict"] == "holds"]
    assert region["summary"].startswith(
        "All the paper's claims hold together" + (" on both" if holds_together else " nowhere")
    )


@pytest.mark.slow
def test_the_actuator_maps_are_recomputed_from_their_runs_and_run_what_they_say(study):
    from sensorless_ctrl.metrics import compute_metrics
    from sensorless_ctrl.study.actuators import drive_overrides
    from sensorless_ctrl.study.config import overrides
    from sensorless_ctrl.study.runner import BANDS_RAD, T_STEADY_S

    out = study
    maps = json.loads((out / "actuators.json").read_text())
    records = _records(out)
    band = maps["band_rad"]
    assert [(c["bandwidth_hz"], c["delay_samples"]) for c in maps["drive"]] == [(0.0, 0), (50.0, 2)]
    assert len(maps["flexible"]) == len(TINY.flex_stiffness_nm_rad)
    assert maps["runs"] == 2 * TINY.n_actuator * (len(maps["drive"]) + len(maps["flexible"]))  # both laws, rose
    for cell in [*maps["drive"], *maps["flexible"]]:
        if "bandwidth_hz" in cell:
            group = f"actuator:bandwidth={cell['bandwidth_hz']:g},delay={cell['delay_samples']}"
        else:
            group = f"flexible:stiffness={cell['stiffness_nm_rad']:g}"
        recs = [r for r in records if r["group"] == group]
        assert len(recs) == 2 * TINY.n_actuator
        for v in cell["verdicts"]:
            _assert_verdict(v, _outcomes_from_records(recs, v["path"], band)[v["claim"]])
        for label, key in (("super_twisting+levant", "proposed"), ("do_ctc+velocity_sensor", "do_ctc")):
            amps = [np.sqrt(np.mean(np.square(r["metrics"]["chatter_e_rad"]))) for r in recs if r["label"] == label]
            assert amps and cell["chatter_e_rad"][key] == pytest.approx(np.median(amps), rel=1e-12)
            share = np.mean([r["diverged"] for r in recs if r["label"] == label])
            assert cell["diverged"][key] == share
        ratio = cell["chatter_e_rad"]["ratio"]
        assert ratio == pytest.approx(cell["chatter_e_rad"]["proposed"] / cell["chatter_e_rad"]["do_ctc"])
    # One run of the slowest loop with the longest delay, again from its scenario: the record is that run's.
    rec = next(r for r in records if r["group"] == "actuator:bandwidth=50,delay=2" and r["label"].startswith("super"))
    cal = json.loads((out / "calibration.json").read_text())
    over = {**overrides(rec["path"], rec["label"], rec["info"], cal, TINY.duration_s), **drive_overrides(50.0, 2)}
    scenario = base_scenario(rec["path"], rec["label"]).with_overrides(over)
    again = compute_metrics(scenario.run(), BANDS_RAD[-1], T_STEADY_S)
    np.testing.assert_allclose(again.iae, rec["metrics"]["iae"], rtol=1e-9)
    np.testing.assert_allclose(again.chatter_e_rad, rec["metrics"]["chatter_e_rad"], rtol=1e-9)
    ideal = next(r for r in records if r["group"] == "actuator:bandwidth=0,delay=0" and r["info"] == rec["info"]
                 and r["label"] == rec["label"])  # fmt: skip
    assert ideal["metrics"]["iae"] != rec["metrics"]["iae"]  # the drive changed the run
    text = (out / "report.md").read_text()
    assert "## 8. The claims on a real actuator" in text and maps["summary"] in text


def test_the_actuator_maps_sentence_is_computed_from_the_cells():
    from sensorless_ctrl.study.actuators import map_sentence

    def cell(bw, d, holding, ratio, diverged=0.0):
        verdicts = [
            {"path": "rose", "claim": c, "verdict": "holds" if c in holding else "does not hold"}
            for c in ("estimation_converges", "lower_iae_4_of_5")
        ]
        chat = {"proposed": ratio, "do_ctc": 1.0, "ratio": ratio}
        return {"bandwidth_hz": bw, "delay_samples": d, "verdicts": verdicts, "chatter_e_rad": chat,
                "diverged": {"proposed": diverged, "do_ctc": 0.0}}  # fmt: skip

    both = {"estimation_converges", "lower_iae_4_of_5"}
    drive = [
        cell(0, 0, both, 2.0), cell(500, 0, both, 3.0), cell(50, 0, {"estimation_converges"}, 4.0),
        cell(0, 2, {"lower_iae_4_of_5"}, 0.5), cell(500, 2, both, 5.0), cell(50, 2, both, 6.0, 0.5),
    ]  # fmt: skip
    text = map_sentence(drive, [])
    assert "0 samples: down to 500 Hz; 2 samples: nowhere." in text  # the ideal cell at 2 samples lost one
    assert "more than DO-CTC's in 5 of 6 cells" in text and "0.5 to 6" in text and "2 on the ideal plant" in text
    assert "50 Hz, 2 samples (50 % of the proposed scheme's runs" in text
    assert "lower IAE on at least four of five joints, at 50 Hz with 0 samples" in text


@pytest.mark.slow
def test_report_numbers_come_from_the_computed_results(study):
    out = study
    text = (out / "report.md").read_text()
    with open(out / "prediction.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    for row in rows:  # the calibration section quotes the prediction's errors
        assert f"J{row['joint']} {100 * float(row['rel_error_sta']):+.0f} %" in text
    stored = json.loads((out / "verdicts.json").read_text())
    for section, key in (("## 3.", "identified"), ("### Over a broad prior", "prior")):
        part = text.split(section)[1].split("## 4.")[0].split("### Over")[0 if key == "identified" else -1]
        table = [ln for ln in part.splitlines() if ln.startswith("| circle") or ln.startswith("| rose")]
        # the paper's claims first, this study's finding after them
        verdicts = [v for v in stored[key]["verdicts"] if v["claim"] != "steady_state_4_of_5"]
        verdicts += [v for v in stored[key]["verdicts"] if v["claim"] == "steady_state_4_of_5"]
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
    ident = json.loads((out / "identification.json").read_text())
    point = ident["identified"]
    assert f"the noise bound is {point['noise_rad']:.2g} rad" in text
    assert f"the offsets are {point['offset_scale']:.2g} × the calibrated ones" in text
    for r in ident["leave_one_out"]:
        assert f"| J{r['left_out']} |" in text and f"{r['predicted_ratio']:.3f}" in text
    region = json.loads((out / "region.json").read_text())
    assert region["summary"] in text
    # Table 4 at the identified conditions, to the digits the numerical spread leaves stable.
    rose = ident["absolute"]["rose"]
    digits = ident["numerical_spread"]["digits"]
    line = next(ln for ln in text.splitlines() if ln.startswith("| ours, proposed (paper's units) |"))
    assert line.split("|")[2:7] == [f" {v:.{digits}g} " for v in rose["predicted_sta"]]


@pytest.mark.slow
def test_the_summary_speaks_to_a_reader_of_the_paper_with_the_runs_numbers(study):
    out = study
    text = (out / "report.md").read_text()
    summary = text.split("## Summary")[1].split("## Table 4")[0]
    stored = json.loads((out / "verdicts.json").read_text())
    for claim in CLAIMS:  # the claims in words, never their identifiers
        assert claim not in summary
    paragraphs = {p.split("**")[1]: p for p in summary.split("\n\n") if p.strip().startswith("**")}
    held = paragraphs["What holds."]
    by_claim = {}
    for v in stored["identified"]["verdicts"]:
        by_claim.setdefault(v["claim"], []).append(v)
    for claim in PAPER_CLAIMS:  # each claim in words, with its share of runs on each path
        shares = ", ".join(f"{v['path']} {round(100 * v['fraction'])} %" for v in by_claim[claim])
        assert f"{CLAIMS[claim]} ({shares} of runs)" in held
        words = {v["verdict"] for v in by_claim[claim]}
        if len(words) == 1:  # under the heading of its verdict
            heading = {"holds": "Holds on both paths", "does not hold": "Does not hold on either path",
                       "undecided": "Undecided on both paths"}[words.pop()]  # fmt: skip
            start = held.index(f"{heading}: ")
            heads = ("Holds on", "Does not hold on", "Undecided on", "Differs between", "All of them")
            end = min([i for h in heads if (i := held.find(h, start + 1)) > start] or [len(held)])
            assert start < held.index(f"{CLAIMS[claim]} ({shares}") < end
    # the finding is apart from the paper's claims
    assert "lower RMS error after 3 s" not in held
    assert "lower RMS error after 3 s" in paragraphs["A finding, not a claim of the paper."]
    # the band, derived from DO-CTC, is given up front with its value
    assert f"a band of {stored['band_rad'] * 1e3:.3g} mrad" in paragraphs["The band."]
    # torque: recomputed here from the Monte Carlo records, independently of the study's code
    mc = json.loads((out / "montecarlo.json").read_text())
    for path in ("circle", "rose"):
        pairs = {}
        for r in mc:
            if r["path"] == path and r["metrics"]:
                pairs.setdefault(r["info"]["index"], {})[r["label"]] = r["metrics"]
        tv = [np.sum(p["super_twisting+levant"]["tv_tau"]) / np.sum(p["do_ctc+velocity_sensor"]["tv_tau"])
              for p in pairs.values() if len(p) == 2]  # fmt: skip
        torque = paragraphs["Torque."].split("; its effort")[0]
        assert f"{np.median(tv):.2g}× on the {path}" in torque or f"{np.median(tv):.2g}× on both paths" in torque
    assert stored["torque_ratios"]["rose"]["tv_tau"]["n"] == len(tv)


@pytest.mark.slow
def test_the_stage_table_is_measured_by_the_run_and_counts_every_run(study):
    out = study
    stages = json.loads((out / "stages.json").read_text())
    names = [s["stage"] for s in stages]
    assert names[0] == "calibration" and "monte carlo" in names and names[-1] == "figures of the study"
    # a fresh study: every record on disk was run by exactly one stage, none reused
    assert sum(s["runs"] for s in stages) == len(_records(out)) and sum(s["reused"] for s in stages) == 0
    for s in stages:
        if s["runs"]:
            assert 0 < s["rollout_s"] <= s["wall_s"] + 1e-3  # on one worker the rollouts are inside the stage's time
            assert s["rollout_bound_s"] == pytest.approx(s["rollout_s"] / 1)  # the study ran on one worker
            assert s["ratio"] == pytest.approx(s["wall_s"] / s["rollout_bound_s"])
            assert s["us_per_run_step"] == pytest.approx(1e6 * s["rollout_s"] / s["run_steps"])
    mc = next(s for s in stages if s["stage"] == "monte carlo")
    assert mc["run_steps"] == sum(round(TINY.duration_s / 1e-4) for r in _records(out) if r["group"] == "montecarlo")
    text = (out / "report.md").read_text()
    assert "## Where the time went" in text and "| monte carlo | " in text


@pytest.mark.slow
def test_identification_json_holds_the_fit_residuals_and_the_leave_one_out(study):
    out = study
    ident = json.loads((out / "identification.json").read_text())
    for name, joints in (("all", [1, 2, 3, 4, 5]), ("j2_j5", [2, 3, 4, 5])):
        fit = ident["fit"][name]
        assert fit["joints"] == joints and fit["dof"] == len(joints) - 2
        assert len(fit["residual_log"]) == 5 and len(fit["rel_error"]) == 5
        np.testing.assert_allclose(np.exp(fit["residual_log"]) - 1, fit["rel_error"], rtol=1e-12)
        np.testing.assert_allclose(
            np.mean(np.square(np.asarray(fit["residual_log"])[np.asarray(joints) - 1])), fit["loss"], rtol=1e-9
        )
    assert [r["left_out"] for r in ident["leave_one_out"]] == [1, 2, 3, 4, 5]
    # The per-cell ratios are the stored runs' ratios (geometric mean over the seeds).
    records = [r for r in _records(out) if r["group"] == "identification"]
    for i, noise in enumerate(ident["noise_rad"]):
        for k, scale in enumerate(ident["offset_scale"]):
            cell = [r for r in records if r["info"]["noise_amplitude"] == noise and r["info"]["offset_scale"] == scale]
            by = {(r["label"], r["info"]["seed_index"]): np.asarray(r["metrics"]["iae"]) for r in cell}
            logs = [
                np.log(by[("super_twisting+levant", s)] / by[("do_ctc+velocity_sensor", s)])
                for s in range(TINY.id_seeds)
            ]
            np.testing.assert_allclose(ident["cell_ratio"][i][k], np.exp(np.mean(logs, axis=0)), rtol=1e-12)


def _comparable(out):
    """The study's records by key, without the wall time (the one field a worker's speed changes)."""
    return {r["key"]: {k: v for k, v in r.items() if k != "wall_s"} for r in _records(out)}


@pytest.mark.slow
def test_a_study_on_a_dask_cluster_interrupted_and_resumed_gives_the_local_records(study, tmp_path, monkeypatch):
    """On a LocalCluster of 2 workers: the records of one local worker, bit for bit, through an interruption."""
    distributed = pytest.importorskip("distributed")
    from sensorless_ctrl.batch import RecordStore
    from sensorless_ctrl.errors import Interrupted

    stored = RecordStore.store
    count = {"n": 0}

    def store_then_stop(self, key, record):
        stored(self, key, record)
        count["n"] += 1
        if count["n"] == 30:  # Ctrl-C after the 30th record, in the middle of the stages submitted together
            raise KeyboardInterrupt

    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None
    ) as cluster:
        monkeypatch.setattr(RecordStore, "store", store_then_stop)
        with pytest.raises(Interrupted, match="kept 30 finished runs"):
            run_study(tmp_path / "dask", TINY, scheduler=cluster.scheduler_address, figures=False)
        monkeypatch.setattr(RecordStore, "store", stored)
        result = run_study(tmp_path / "dask", TINY, scheduler=cluster.scheduler_address, figures=False)
    assert sum(s["reused"] for s in result.stages) == 30  # resumed: the kept runs are not run again
    assert sum(s["runs"] for s in result.stages) == len(_records(study)) - 30
    assert _comparable(tmp_path / "dask") == _comparable(study)
    assert all(s["rollout_bound_s"] == pytest.approx(s["rollout_s"] / 2) for s in result.stages)  # 2 workers


def test_a_study_refuses_workers_and_a_scheduler_together_and_a_dead_scheduler_leaves_nothing(tmp_path, capsys):
    from sensorless_ctrl.cli import main

    assert (
        main(
            ["reproduce", "--quick", "--workers", "2", "--scheduler", "tcp://127.0.0.1:9", "--out", str(tmp_path / "a")]
        )
        == 2
    )
    assert "give --workers or --scheduler, not both" in capsys.readouterr().err
    with pytest.raises(InvalidParameterError, match="scheduler"):
        run_study(tmp_path / "b", TINY, scheduler="tcp://127.0.0.1:9")
    assert list(tmp_path.iterdir()) == []


def test_study_refuses_an_existing_folder_and_bad_workers(tmp_path):
    with pytest.raises(OutputExistsError, match="already exists"):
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


# ------------------------------------------------------- identification


def _synthetic(noise, scales, x0, y0, slopes, off=None, seeds=2):
    """Log ratios linear in (log10 noise, log10 scale) through the paper's at (x0, y0): bilinear exactly."""
    from sensorless_ctrl.study.identification import PAPER_RATIO, axis_of_noise

    x, y = axis_of_noise(noise), np.log10(scales)
    log_r = (
        np.log(PAPER_RATIO)[None, None, :] + slopes[0] * (x[:, None, None] - x0) + slopes[1] * (y[None, :, None] - y0)
    )
    if off is not None:
        log_r = log_r + off
    ratios = np.repeat(np.exp(log_r)[:, :, None, :], seeds, axis=2)
    rows = {"super_twisting+levant": ratios, "do_ctc+velocity_sensor": np.ones_like(ratios)}
    return ratios, rows


def test_the_fit_recovers_known_conditions_and_the_left_out_joint():
    from sensorless_ctrl.study.identification import FINE, fit_identification

    noise, scales = (0.0, 1e-6, 1e-5, 1e-4), (0.3, 3.0, 30.0)
    # The truth on a point of the fine grid: x in [-7, -4] in 60 steps, y in [log 0.3, log 30].
    x0 = -7 + 3 * 36 / (FINE - 1)
    y0 = np.log10(0.3) + 2 * 24 / (FINE - 1)
    slopes = (np.array([0.5, -0.2, 0.3, 0.1, -0.4]), np.array([-0.3, 0.2, 0.1, -0.5, 0.25]))
    ratios, rows = _synthetic(noise, scales, x0, y0, slopes)
    ident = fit_identification(noise, scales, ratios, rows)
    fit = ident["fit"]["all"]
    assert fit["log10_noise"] == pytest.approx(x0, abs=1e-9) and fit["log10_scale"] == pytest.approx(y0, abs=1e-9)
    assert fit["loss"] < 1e-20 and fit["dof"] == 3
    np.testing.assert_allclose(fit["rel_error"], 0.0, atol=1e-9)
    for r in ident["leave_one_out"]:  # four exact ratios pin the point down: the fifth is predicted exactly
        assert r["rel_error"] == pytest.approx(0.0, abs=1e-9)
    assert ident["within_20_percent"]["exists"]
    np.testing.assert_allclose(ident["rows_at_fit_rad_s"]["super_twisting+levant"], fit["ratio"], rtol=1e-12)


def test_a_joint_that_fits_nowhere_is_named_as_the_one_that_prevents_a_common_region():
    from sensorless_ctrl.study.identification import fit_identification

    noise, scales = (0.0, 1e-6, 1e-5, 1e-4), (0.3, 3.0, 30.0)
    slopes = (np.array([0.5, -0.2, 0.3, 0.1, -0.4]), np.array([-0.3, 0.2, 0.1, -0.5, 0.25]))
    off = np.array([0.0, 0.0, np.log(3.0), 0.0, 0.0])  # J3 three times the paper's ratio everywhere near the truth
    ratios, rows = _synthetic(noise, scales, -5.5, 0.0, slopes, off)
    ident = fit_identification(noise, scales, ratios, rows)
    twenty = ident["within_20_percent"]
    assert not twenty["exists"] and 3 in twenty["blocking_joints"]
    # The fit on J2-J5 still contains J3, so it cannot be exact; leaving J3 out gives the truth back.
    j3 = ident["leave_one_out"][2]
    assert j3["log10_noise"] == pytest.approx(-5.5, abs=0.06) and j3["log10_scale"] == pytest.approx(0.0, abs=0.04)
    assert j3["rel_error"] == pytest.approx(2.0, rel=0.05)  # predicted the paper's ratio; ours is 3 times it


@pytest.mark.parametrize(("spread", "digits"), [(0.0, 6), (1e-13, 6), (4e-5, 4), (6e-5, 3), (0.078, 2), (0.4, 2)])
def test_stable_digits_are_those_twice_the_spread_leaves_unchanged(spread, digits):
    from sensorless_ctrl.study.estimates import stable_digits

    assert stable_digits(spread) == digits


def test_a_study_configuration_that_cannot_run_is_refused_by_field():
    import dataclasses

    for field, value in (("n_monte_carlo", 0), ("duration_s", -1.0), ("id_scales", (1.0,)), ("id_seeds", 1.5)):
        with pytest.raises(InvalidParameterError, match=field.split("_")[0]):
            dataclasses.replace(TINY, **{field: value}).validated()
    with pytest.raises(InvalidParameterError, match="conditions"):
        TINY.with_conditions(0)
    small = StudyConfig.reduced().with_conditions(4)
    assert (small.n_monte_carlo, small.n_prior, small.n_region, small.n_sensitivity, small.id_seeds) == (4, 2, 1, 1, 1)


@pytest.mark.slow
def test_bench_and_reproduce_give_one_answer(study, tmp_path):
    """bench is the reproduction: on the same configuration and seed, every verdict is the study's."""
    from sensorless_ctrl.study.bench import run_bench

    stored = json.loads((study / "verdicts.json").read_text())
    summary = json.loads((study / "region.json").read_text())["summary"]
    # 2 workers, where the study used 1: a record does not depend on the worker or the batch it ran in.
    bench = run_bench(tmp_path / "bench", workers=2, figures=False, config=TINY)
    assert _comparable(tmp_path / "bench") == _comparable(study)  # bit for bit, but the wall time
    for key, name in (("verdicts", "identified"), ("prior_verdicts", "prior")):
        ours, theirs = getattr(bench.study, key), stored[name]["verdicts"]
        assert [(v["path"], v["claim"]) for v in ours] == [(v["path"], v["claim"]) for v in theirs]
        for a, b in zip(ours, theirs):
            assert {a["verdict"], b["verdict"]} != {"holds", "does not hold"}, (a, b)
            assert (a["successes"], a["n"]) == (b["successes"], b["n"])
    assert bench.study.region["summary"] == summary
    text = (tmp_path / "bench" / "report.md").read_text()
    assert "Generated by `sensorless-ctrl bench`" in text and summary in text
