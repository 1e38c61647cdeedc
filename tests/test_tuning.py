"""Gain tuning: it improves on the start, is reproducible, stays inside the bounds."""

import csv
import json

import pytest

from sensorless_ctrl.cli import main
from sensorless_ctrl.errors import InvalidParameterError
from sensorless_ctrl.scenario import PAPER_SCENARIO_DIR, load_scenario
from sensorless_ctrl.tuning import default_cases, tune

SCEN = PAPER_SCENARIO_DIR / "gentle_circle_super_twisting.toml"


@pytest.fixture(scope="module")
def short():
    return load_scenario(SCEN).with_overrides({"duration_s": 0.3})


@pytest.fixture(scope="module")
def tuned(short):
    bounds = {"a": (10.0, 200.0), "c": (1.0, 20.0)}
    return tune(short, ["a", "c"], 8, cases=[short], bounds=bounds, seed=1), bounds


def test_tuning_improves_the_objective(tuned):
    result, _ = tuned
    assert result.best_objective < result.start_objective
    assert result.start == {"a": 40.0, "c": 5.0}
    assert len(result.history) == 8


def test_tuning_never_leaves_the_bounds(tuned):
    result, bounds = tuned
    for h in result.history:
        for name, (lo, hi) in bounds.items():
            assert lo <= h["values"][name] <= hi


def test_tuning_is_reproducible(short, tuned):
    again = tune(short, ["a", "c"], 8, cases=[short], bounds=tuned[1], seed=1)
    assert [h["objective"] for h in again.history] == [h["objective"] for h in tuned[0].history]
    assert again.best == tuned[0].best


def test_vector_gains_are_tuned_as_a_factor():
    do = load_scenario(PAPER_SCENARIO_DIR / "gentle_circle_do_ctc.toml").with_overrides({"duration_s": 0.2})
    result = tune(do, ["kp"], 3, cases=[do], seed=0)
    start, best = result.start["kp"], result.best["kp"]
    assert start == [375.0, 2375.0, 2375.0, 1375.0, 1125.0]
    ratios = [b / s for b, s in zip(best, start)]
    assert max(ratios) - min(ratios) < 1e-9


def test_default_cases_are_harder(short):
    cases = default_cases(short)
    assert len(cases) == 3
    assert max(cases[1].data["plant"]["payload"]["masses_kg"]) >= max(short.data["plant"]["payload"]["masses_kg"])


def test_bad_tuning_inputs(short):
    with pytest.raises(InvalidParameterError, match="a parameter of the controller"):
        tune(short, ["gain"], 3, cases=[short])
    with pytest.raises(InvalidParameterError, match="budget"):
        tune(short, ["a"], 1, cases=[short])
    with pytest.raises(InvalidParameterError, match="0 < low < high"):
        tune(short, ["a"], 3, cases=[short], bounds={"a": (5.0, 1.0)})
    with pytest.raises(InvalidParameterError, match="names among params"):
        tune(short, ["a"], 3, cases=[short], bounds={"b": (1.0, 5.0)})


def test_tune_command(tmp_path, capsys):
    out = tmp_path / "t"
    code = main(
        [
            "tune",
            str(SCEN),
            "--params",
            "a",
            "--budget",
            "3",
            "--duration",
            "0.2",
            "--single-case",
            "--bounds",
            "a=20:80",
            "--out",
            str(out),
            "--quiet",
        ]
    )
    assert code == 0
    for name in ("best.json", "history.csv", "objective.png", "table.md", "tuned.toml"):
        assert (out / name).is_file()
    assert "best gains" in capsys.readouterr().out


def test_each_gain_set_is_evaluated_once_and_the_tuned_scenario_runs_them(tmp_path, capsys):
    """history.csv has ``budget`` distinct gain sets (the start once); tuned.toml holds the best, on the engine."""
    out = tmp_path / "t"
    argv = ["tune", str(SCEN), "--params", "a,c", "--budget", "6", "--duration", "0.2", "--single-case"]
    argv += ["--bounds", "a=20:80", "--bounds", "c=1:20", "--engine", "compiled", "--out", str(out), "--quiet"]
    assert main(argv) == 0
    rows = list(csv.DictReader((out / "history.csv").open()))
    assert len(rows) == 6
    assert len({(r["a"], r["c"]) for r in rows}) == 6  # the start is not evaluated twice
    best = json.loads((out / "best.json").read_text())
    assert min(float(r["objective"]) for r in rows) == pytest.approx(best["best_objective"], rel=1e-8)
    tuned = load_scenario(out / "tuned.toml")
    assert tuned.spec.engine == "compiled" and tuned.spec.duration_s == 0.2
    assert tuned.spec.controller.params["a"] == pytest.approx(best["best"]["a"])
    assert tuned.spec.controller.params["c"] == pytest.approx(best["best"]["c"])
    start = load_scenario(SCEN).with_overrides({"duration_s": 0.2, "engine": "compiled"})
    base = {k: v for k, v in start.data.items() if k != "controller"}
    assert {k: v for k, v in tuned.data.items() if k != "controller"} == base  # nothing else changed
    # The tuned file runs, and scores the best objective's IAE (single case, same seed as tuning's 0).
    rerun = tuned.with_overrides({"seed": 0})
    met = rerun.metrics_of(rerun.run())
    assert sum(met.iae) <= best["best_objective"] * (1 + 1e-9)


def test_the_chattering_term_is_the_runs_chattering(short):
    """The objective's chattering term is Σ chatter_e_rad × the window after t_settle, from the run's own metrics."""
    from sensorless_ctrl.tuning import _evaluate

    case = short.with_overrides({"metrics.t_settle_s": 0.1})
    values = {"a": 40.0, "c": 5.0}
    base, rows = _evaluate([case], values, 1e-5)
    weighted, _ = _evaluate([case], values, 1e-5, None, 10.0)
    met = case.metrics_of(case.with_overrides({"controller.params": values}).run())
    chatter = sum(met.chatter_e_rad) * met.window_s
    assert chatter > 0
    assert rows[0]["chatter"] == pytest.approx(chatter, rel=1e-12)
    assert weighted == pytest.approx(base + 10.0 * chatter, rel=1e-12)
