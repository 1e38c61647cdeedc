"""The command line, end to end in temporary folders."""

import csv
import json
import os
import re

import numpy as np
import pytest
from scipy.integrate import simpson

from sensorless_ctrl.cli import main
from sensorless_ctrl.scenario import PAPER_SCENARIO_DIR
from sensorless_ctrl.simulate import SimulationResult
from sensorless_ctrl.study.paper import DO, PAPER_TABLE4, STA
from sensorless_ctrl.symbolic import c_compiler

FIGURES = {
    "circle_tool_path",
    "circle_joints",
    "circle_errors",
    "circle_torques",
    "circle_estimation",
    "circle_errors_after_1s",
    "rose_errors_after_1s",
    "rose_tool_path",
    "rose_joints",
    "rose_errors",
    "rose_torques",
    "rose_estimation",
    "payload",
    "disturbance",
}
#: The study's figures, in the same folder (bench is the reproduction).
STUDY_FIGURES = {
    "calibration",
    "verdict_vs_band",
    "identification",
    "region_map",
    "actuator_map",
    "iae_distributions",
    "error_envelopes",
    "stability_map",
    "sensitivity",
}
#: The smallest study bench runs in these tests: 2 Monte Carlo conditions per path, 1 s runs.
SMALL = ["--conditions", "2"]


@pytest.fixture(scope="module")
def bench_dirs(tmp_path_factory):
    base = tmp_path_factory.mktemp("bench")
    outs = []
    # b: every sample stored; no figures (the figures are a's to check, and drawing them twice costs).
    for name, extra in (("a", []), ("b", ["--full-histories", "--no-figures"])):
        out = base / name
        assert main(["bench", "--out", str(out), "--duration", "1", "--quiet", *SMALL, *extra]) == 0
        outs.append(out)
    return outs


@pytest.mark.slow
def test_bench_writes_every_file(bench_dirs, capsys):
    out = bench_dirs[0]
    assert (out / "iae.csv").is_file() and (out / "metrics.json").is_file() and (out / "report.md").is_file()
    assert {p.stem for p in (out / "figures").glob("*.png")} == FIGURES | STUDY_FIGURES
    assert {p.stem for p in (out / "figures").glob("*.gif")} == {"circle_animation", "rose_animation"}
    assert not (bench_dirs[1] / "figures").exists() or not list((bench_dirs[1] / "figures").iterdir())
    rows = list(csv.reader(open(out / "iae.csv")))
    assert rows[0] == ["path", "controller", "j1", "j2", "j3", "j4", "j5"]
    assert {(r[0], r[1]) for r in rows[1:]} == {
        ("circle", "super_twisting+levant"),
        ("circle", "do_ctc+velocity_sensor"),
        ("rose", "super_twisting+levant"),
        ("rose", "do_ctc+velocity_sensor"),
    }
    metrics = json.loads((out / "metrics.json").read_text())
    keys = {
        "iae",
        "ise",
        "itae",
        "rms_after",
        "peak_after",
        "convergence_time_s",
        "effort",
        "tv_tau",
        "rms_est_q_after",
        "rms_est_v_after",
    }
    for run in metrics["runs"]:
        assert keys <= set(run["metrics"])
        assert len(run["metrics"]["iae"]) == 5
        assert run["engine"] == ("compiled" if c_compiler() else "python")
        # runs/ holds the histories every 1 ms (10 samples): the IAE from them is close, not equal.
        data = SimulationResult.load(out / run["data"])
        assert data.meta["decimated_every"] == 10 and np.allclose(np.diff(data.t_s), 1e-3)
        np.testing.assert_allclose(run["metrics"]["iae"], np.trapezoid(np.abs(data.e), data.t_s, axis=0), rtol=0.02)
    # With --full-histories every sample is kept: Simpson's rule on them (a second method) agrees.
    for run in json.loads((bench_dirs[1] / "metrics.json").read_text())["runs"]:
        data = SimulationResult.load(bench_dirs[1] / run["data"])
        assert "decimated_every" not in data.meta
        np.testing.assert_allclose(run["metrics"]["iae"], simpson(np.abs(data.e), x=data.t_s, axis=0), rtol=1e-3)
    report = (out / "report.md").read_text()
    for name, values in (("paper, proposed", PAPER_TABLE4[STA]), ("paper, DO-CTC", PAPER_TABLE4[DO])):
        assert f"| {name} | " + " | ".join(f"{v:.4f}" for v in values) + " |" in report  # the paper's Table 4
    for run in metrics["runs"]:  # the benchmark's runs beside it, every number
        row = f"| {run['path']} | {run['controller']} | " + " | ".join(f"{v:.4g}" for v in run["metrics"]["iae"])
        assert row in report
    # Its verdicts are the study's, over conditions: no verdict is taken on the benchmark's own runs.
    assert "## 3. The paper's claims at the identified conditions" in report
    assert "one condition states no verdict" in report
    study = json.loads((out / "verdicts.json").read_text())["identified"]["verdicts"]
    assert study and all(v["n"] == 2 for v in study)
    assert "figures/circle_errors.png" in report and "figures/identification.png" in report
    assert "figures/rose_animation.gif" in report
    assert not any(p.name.startswith(".") for p in out.parent.iterdir())  # no partial folder left


@pytest.mark.slow
def test_same_seed_gives_identical_iae(bench_dirs):
    a, b = bench_dirs
    assert (a / "iae.csv").read_text() == (b / "iae.csv").read_text()


@pytest.mark.slow
def test_no_overwrite_without_force(bench_dirs, capsys):
    out = bench_dirs[0]
    before = (out / "iae.csv").read_text()
    assert main(["bench", "--out", str(out), "--duration", "0.2", "--quiet", "--no-figures", *SMALL]) == 2
    assert "pass --force" in capsys.readouterr().err
    assert (out / "iae.csv").read_text() == before
    assert main(["bench", "--out", str(out), "--duration", "0.2", "--quiet", "--force", "--no-figures", *SMALL]) == 0
    assert (out / "iae.csv").read_text() != before
    assert not any(p.name.startswith(".") for p in out.parent.iterdir())


def test_run_command(tmp_path, capsys):
    out = tmp_path / "run"
    argv = ["run", str(PAPER_SCENARIO_DIR / "gentle_rose_do_ctc.toml"), "--out", str(out), "--duration", "0.3"]
    code = main([*argv, "--quiet", "--csv"])
    assert code == 0
    for name in ("result.npz", "result.csv", "metrics.json", "figures/joints.png", "figures/errors.png"):
        assert (out / name).is_file(), name
    res = SimulationResult.load(out / "result.npz")
    lines = (out / "result.csv").read_text().splitlines()
    header = lines[0].split(",")
    assert header[:2] == ["t", "q1"] and len(header) == 1 + 9 * 5 + 1
    assert len(lines) == 1 + len(res.t_s)
    assert res.t_s[-1] == pytest.approx(0.3)
    out_text = capsys.readouterr().out
    assert "iae" in out_text
    # the last line names the engine that ran (a 0.3 s run steps its plant on Pinocchio)
    assert f"simulated ({res.meta['engine']} engine)" in out_text.strip().splitlines()[-1]
    assert res.meta["engine"] != "python" or res.meta["plant_step"] == "numpy"
    assert main(["run", str(PAPER_SCENARIO_DIR / "gentle_rose_do_ctc.toml"), "--out", str(out), "--quiet"]) == 2
    # Light by default: no CSV; --csv-every N keeps every N-th sample of it (the npz keeps them all).
    light = tmp_path / "light"
    assert main([*argv[:3], str(light), *argv[4:], "--quiet"]) == 0
    assert not (light / "result.csv").exists() and (light / "result.npz").is_file()
    every = tmp_path / "every"
    assert main([*argv[:3], str(every), *argv[4:], "--quiet", "--csv", "--csv-every", "10"]) == 0
    rows = (every / "result.csv").read_text().splitlines()[1:]
    assert len(rows) == len(res.t_s[::10]) and float(rows[1].split(",")[0]) == pytest.approx(res.t_s[10])


def test_run_bad_scenario(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text("durration_s = 1.0\n")
    assert main(["run", str(bad), "--out", str(tmp_path / "o")]) == 2
    assert "unknown key 'durration_s'" in capsys.readouterr().err


def test_list(capsys):
    assert main(["list"]) == 0
    out = capsys.readouterr().out
    for word in ("catalyst5", "ur5", "panda", "circle", "rose", "levant", "super_twisting", "do_ctc", "lambda0"):
        assert word in out


@pytest.mark.parametrize("robot", ["catalyst5", "ur5"])
def test_reference_command(tmp_path, robot, capsys):
    out = tmp_path / "ref.csv"
    assert main(["reference", "--path", "rose", "--robot", robot, "--duration", "2", "--out", str(out), "--plot"]) == 0
    lines = out.read_text().splitlines()
    n = 5 if robot == "catalyst5" else 6
    header = lines[0].split(",")
    assert header[:4] == ["t", "x_d", "y_d", "z_d"]
    assert header[4:] == [f"q{j}" for j in range(1, n + 1)] + [f"dq{j}" for j in range(1, n + 1)] + [
        f"ddq{j}" for j in range(1, n + 1)
    ]
    assert len(lines) == 2002
    assert out.with_suffix(".png").is_file()


@pytest.mark.parametrize("command", [[], ["run"], ["bench"], ["list"], ["reference"]])
def test_help_everywhere(command, capsys):
    with pytest.raises(SystemExit) as info:
        main([*command, "--help"])
    assert info.value.code == 0
    assert "usage: sensorless-ctrl" in capsys.readouterr().out


@pytest.mark.parametrize("value", ["0", "-1", "x", "1.5", str((os.cpu_count() or 1) + 1)])
@pytest.mark.parametrize("command", [["bench"], ["reproduce", "--out", "never"], ["sweep", "s.toml", "--n", "1"]])
def test_workers_are_one_to_the_cores_or_auto(command, value, capsys):
    """--workers 0 once meant every core while -1 was refused; 24 on 2 cores forked 24 processes."""
    with pytest.raises(SystemExit) as info:
        main([*command, "--workers", value])
    assert info.value.code == 2
    assert "expected 'auto' or a whole number from 1 to" in capsys.readouterr().err


def test_no_animation_draws_the_figures_but_no_animation(monkeypatch):
    import sensorless_ctrl.study.bench as bench

    seen = {}

    def record(*args, **kwargs):
        seen.update(kwargs)
        raise SystemExit(0)

    monkeypatch.setattr(bench, "run_bench", record)
    for argv, animations, figures in (
        (["bench", "--no-animation"], False, True),
        (["bench", "--no-figures"], False, False),
        (["bench"], True, True),
    ):
        with pytest.raises(SystemExit):
            main([*argv, "--quiet"])
        assert (seen["animations"], seen["figures"]) == (animations, figures), argv


def test_workers_auto_is_every_core():
    from sensorless_ctrl.cli import build_parser

    args = build_parser().parse_args(["bench", "--workers", "auto"])
    assert args.workers is None  # every core, never more workers than runs (run_cases caps it)


def test_paths_that_cannot_be_used_give_one_line(tmp_path, capsys):
    """--out /proc/x gave FileNotFoundError, sweep --out onto a file FileExistsError, reference --out onto a
    folder IsADirectoryError, and a URDF without joints 'max() arg is an empty sequence'."""
    scenario = str(PAPER_SCENARIO_DIR / "gentle_circle_do_ctc.toml")
    afile, adir = tmp_path / "afile", tmp_path / "adir"
    afile.write_text("")
    adir.mkdir()
    nojoint = tmp_path / "nojoint.urdf"
    nojoint.write_text('<robot name="none"><link name="base"/></robot>')
    for argv, words in (
        (["run", scenario, "--duration", "0.05", "--out", "/proc/x", "--quiet"], "cannot use"),
        (["sweep", scenario, "--n", "1", "--duration", "0.05", "--out", str(afile)], "this is a file"),
        (["reference", "--path", "circle", "--duration", "0.1", "--out", str(adir)], "this is a folder"),
        (["reference", "--robot", str(nojoint), "--path", "circle", "--out", str(tmp_path / "r.csv")], "no movable"),
    ):
        assert main(argv) == 2, argv
        err = capsys.readouterr().err
        assert words in err and "Traceback" not in err and len(err.strip().splitlines()) == 1, (argv, err)


def test_a_failed_run_leaves_no_staging_folder(tmp_path, capsys):
    scenario = str(PAPER_SCENARIO_DIR / "gentle_circle_do_ctc.toml")
    assert main(["run", scenario, "--duration", "1e9", "--out", str(tmp_path / "r"), "--quiet"]) == 2
    assert "fits in memory" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []  # neither r nor .r.partial-PID


def test_reference_shows_the_ik_progress_unless_quiet(tmp_path, capsys):
    out = tmp_path / "ref.csv"
    assert main(["reference", "--path", "circle", "--duration", "1", "--out", str(out)]) == 0
    err = capsys.readouterr().err
    assert "reference circle: IK" in err and "100%" in err
    assert main(["reference", "--path", "circle", "--duration", "1", "--out", str(out), "--quiet"]) == 0
    assert capsys.readouterr().err == ""
    table = np.loadtxt(out, delimiter=",", skiprows=1)
    assert table.shape == (1001, 1 + 3 + 3 * 5) and np.isclose(table[-1, 0], 1.0)


def test_run_says_when_it_compiles(tmp_path, capsys, monkeypatch):
    """On a cold cache the compiled engine's build is a line before and after, not a silent wait."""
    monkeypatch.setenv("SENSORLESS_CTRL_CACHE", str(tmp_path / "cache"))
    argv = ["run", str(PAPER_SCENARIO_DIR / "gentle_circle_super_twisting.toml"), "--duration", "0.02"]
    assert main([*argv, "--engine", "compiled", "--out", str(tmp_path / "cold")]) == 0
    err = capsys.readouterr().err
    assert "compiling the rollout of super_twisting and its plant (once: the cache keeps it)" in err
    assert re.search(r"compiled the rollout of super_twisting and its plant in \d+\.\d s", err)
    assert main([*argv, "--engine", "compiled", "--out", str(tmp_path / "warm")]) == 0
    assert "compiling" not in capsys.readouterr().err  # kept: nothing to say
