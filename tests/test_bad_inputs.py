"""A catalogue of bad invocations, on the command line and through the API.

Each entry gives the exit code (or the exception class) and a fragment of the message it must
produce; no output may hold a traceback, and no entry may leave a ``.part`` or ``.partial``
file behind.
"""

from __future__ import annotations

import json
import re
import zipfile
from pathlib import Path

import numpy as np
import pytest

from sensorless_ctrl import errors
from sensorless_ctrl.cli import main
from sensorless_ctrl.result import SimulationResult
from sensorless_ctrl.scenario import PAPER_SCENARIO_DIR, load_scenario

DO = PAPER_SCENARIO_DIR / "gentle_circle_do_ctc.toml"
STA = PAPER_SCENARIO_DIR / "gentle_circle_super_twisting.toml"
DO_TEXT = DO.read_text(encoding="utf-8")
STA_TEXT = STA.read_text(encoding="utf-8")


def _edit(text: str, old: str, new: str) -> str:
    assert old in text, old
    return text.replace(old, new, 1)


#: Scenario files: name -> text (written to the test's folder).
FILES = {
    "not_toml": "duration_s = = 3\n",
    "empty": "",
    "cut_before_controller": DO_TEXT[: DO_TEXT.index("[controller]")],
    "cut_mid_line": DO_TEXT[: DO_TEXT.index("t_settle_s = 2.0") + len("t_settle_s = 2")],
    "unknown_key": _edit(DO_TEXT, "seed = 2025", "seed = 2025\nsed = 1"),
    "unknown_robot": _edit(DO_TEXT, 'name = "catalyst5"', 'name = "nosuch"'),
    "floating_base": _edit(DO_TEXT, 'name = "catalyst5"', 'name = "talos"'),
    "robot_name_type": _edit(DO_TEXT, 'name = "catalyst5"', "name = 5"),
    "tool_frame": _edit(DO_TEXT, 'name = "catalyst5"', 'name = "catalyst5"\ntool_frame = "nosuchframe"'),
    "plant_saturate_string": _edit(DO_TEXT, "saturate = false", 'saturate = "false"'),
    "plant_saturate_number": _edit(DO_TEXT, "saturate = false", "saturate = 7"),
    "controller_saturate": _edit(DO_TEXT, 'name = "do_ctc"', 'name = "do_ctc"\nparams = { saturate = "no" }'),
    "disturbance_joint": _edit(STA_TEXT, "joints = [1, 2, 3, 4]", "joints = [1, 2, 9, 4]"),
    "disturbance_amplitudes": _edit(STA_TEXT, "amplitude_nm = [0.5, 1.0, 0.5, 0.15]", "amplitude_nm = [0.5, 1.0]"),
    "disturbance_kind": _edit(STA_TEXT, 'kind = "sinusoid"', 'kind = "chirp"'),
    "out_of_reach": _edit(DO_TEXT, 'path = "circle"', 'path = "circle"\ncenter = [2.0, 0.0, 0.5]'),
    "negative_duration": _edit(DO_TEXT, "duration_s = 10.0", "duration_s = -1.0"),
    "string_duration": _edit(DO_TEXT, "duration_s = 10.0", 'duration_s = "10"'),
    "huge_duration": _edit(DO_TEXT, "duration_s = 10.0", "duration_s = 1e9"),
    "zero_step": _edit(DO_TEXT, "h_s = 1e-4", "h_s = 0.0"),
    "nan_step": _edit(DO_TEXT, "h_s = 1e-4", "h_s = nan"),
    "unknown_observer": _edit(DO_TEXT, 'name = "velocity_sensor"', 'name = "kalman9"'),
    "unknown_controller": _edit(DO_TEXT, 'name = "do_ctc"', 'name = "mpc9"'),
    "unknown_controller_param": _edit(DO_TEXT, 'name = "do_ctc"', 'name = "do_ctc"\nparams = { kq = 1.0 }'),
    "noise_kind": _edit(DO_TEXT, 'kind = "uniform"', 'kind = "pink"'),
    "offset_string": _edit(DO_TEXT, "offset_rad = 0.1", 'offset_rad = "a"'),
    "offset_length": _edit(DO_TEXT, "offset_rad = 0.1", "offset_rad = [0.1, 0.2]"),
    "offset_nan": _edit(DO_TEXT, "offset_rad = 0.1", "offset_rad = nan"),
    "engine": _edit(DO_TEXT, "seed = 2025", 'seed = 2025\nengine = "gpu"'),
    "path_name": _edit(DO_TEXT, 'path = "circle"', 'path = "square"'),
    "mass_factors_length": _edit(DO_TEXT, "mass_factors = [1.08, 0.92, 1.06, 0.95, 1.04]", "mass_factors = [1.0, 1.0]"),
    "mass_factors_negative": _edit(
        DO_TEXT, "mass_factors = [1.08, 0.92, 1.06, 0.95, 1.04]", "mass_factors = [1.0, -1.0, 1.0, 1.0, 1.0]"
    ),
    "payload_times": _edit(DO_TEXT, "times_s = [0.0, 2.0, 6.0]", "times_s = [0.0, 6.0, 2.0]"),
    "levant_gain": _edit(STA_TEXT, 'name = "levant"', 'name = "levant"\nparams = { L = -1.0 }'),
    "observer_param": _edit(STA_TEXT, 'name = "levant"', 'name = "levant"\nparams = { order = "two" }'),
    "seed_string": _edit(DO_TEXT, "seed = 2025", 'seed = "x"'),
    "band_zero": _edit(DO_TEXT, "band_rad = 5e-3", "band_rad = 0.0"),
    "sample_time_below_step": _edit(DO_TEXT, "Ts_s = 1e-4", "Ts_s = 1e-5"),
    "section_is_value": _edit(DO_TEXT, "[initial]\noffset_rad = 0.1", "initial = 3"),
}

NO_JOINT_URDF = '<robot name="none"><link name="base"/></robot>\n'


@pytest.fixture
def files(tmp_path: Path) -> dict[str, str]:
    out = {}
    for name, text in FILES.items():
        path = tmp_path / f"{name}.toml"
        path.write_text(text, encoding="utf-8")
        out[name] = str(path)
    (tmp_path / "nojoint.urdf").write_text(NO_JOINT_URDF)
    (tmp_path / "broken.urdf").write_text("<robot name='x'><link")
    (tmp_path / "afile").write_text("")
    (tmp_path / "adir").mkdir()
    (tmp_path / "taken").mkdir()
    np.savez(tmp_path / "notresult.npz", x=np.zeros(3))
    with zipfile.ZipFile(tmp_path / "truncated.npz", "w") as z:
        z.writestr("t_s.npy", b"\x93NUMPY")
    (tmp_path / "truncated.npz").write_bytes((tmp_path / "truncated.npz").read_bytes()[:30])
    out["dir"] = str(tmp_path)
    return out


def at(f: dict[str, str], name: str) -> str:  # a path in the test's folder
    return str(Path(f["dir"]) / name)


# (id, argv builder, exit code, fragment of stderr)
CLI_CASES = [
    ("missing-file", lambda f: ["run", at(f, "nosuch.toml"), "--out", at(f, "o")], 2, "does not exist"),
    ("not-toml", lambda f: ["run", f["not_toml"], "--out", at(f, "o")], 2, "is not valid TOML"),
    ("empty-file", lambda f: ["run", f["empty"], "--out", at(f, "o")], 2, "does not state robot.name"),
    ("cut-before-table", lambda f: ["run", f["cut_before_controller"], "--out", at(f, "o")], 2, "controller.name"),
    ("cut-mid-line", lambda f: ["run", f["cut_mid_line"], "--out", at(f, "o")], 2, "looks cut short"),
    ("unknown-key", lambda f: ["run", f["unknown_key"], "--out", at(f, "o")], 2, "unknown key 'sed'"),
    ("unknown-robot", lambda f: ["run", f["unknown_robot"], "--out", at(f, "o")], 2, "unknown robot 'nosuch'"),
    ("floating-base", lambda f: ["run", f["floating_base"], "--out", at(f, "o")], 2, "floating-base"),
    ("robot-name-type", lambda f: ["run", f["robot_name_type"], "--out", at(f, "o")], 2, "robot.name"),
    ("tool-frame", lambda f: ["run", f["tool_frame"], "--out", at(f, "o")], 2, "robot.tool_frame = 'nosuchframe'"),
    ("saturate-string", lambda f: ["run", f["plant_saturate_string"], "--out", at(f, "o")], 2, "plant.saturate"),
    ("saturate-number", lambda f: ["run", f["plant_saturate_number"], "--out", at(f, "o")], 2, "plant.saturate"),
    ("controller-saturate", lambda f: ["run", f["controller_saturate"], "--out", at(f, "o")], 2, "saturate = 'no'"),
    (
        "disturbance-joint",
        lambda f: ["run", f["disturbance_joint"], "--out", at(f, "o")],
        2,
        "plant.disturbance.1.joints",
    ),
    (
        "disturbance-amplitudes",
        lambda f: ["run", f["disturbance_amplitudes"], "--out", at(f, "o")],
        2,
        "plant.disturbance.1.amplitude_nm",
    ),
    ("disturbance-kind", lambda f: ["run", f["disturbance_kind"], "--out", at(f, "o")], 2, "chirp"),
    ("out-of-reach", lambda f: ["run", f["out_of_reach"], "--out", at(f, "o")], 2, "out of the arm's reach"),
    ("negative-duration", lambda f: ["run", f["negative_duration"], "--out", at(f, "o")], 2, "duration_s"),
    ("string-duration", lambda f: ["run", f["string_duration"], "--out", at(f, "o")], 2, "duration_s"),
    ("huge-duration", lambda f: ["run", f["huge_duration"], "--out", at(f, "o")], 2, "memory"),
    ("zero-step", lambda f: ["run", f["zero_step"], "--out", at(f, "o")], 2, "h_s"),
    ("nan-step", lambda f: ["run", f["nan_step"], "--out", at(f, "o")], 2, "h_s"),
    ("unknown-observer", lambda f: ["run", f["unknown_observer"], "--out", at(f, "o")], 2, "kalman9"),
    ("unknown-controller", lambda f: ["run", f["unknown_controller"], "--out", at(f, "o")], 2, "mpc9"),
    ("controller-param", lambda f: ["run", f["unknown_controller_param"], "--out", at(f, "o")], 2, "kq"),
    ("noise-kind", lambda f: ["run", f["noise_kind"], "--out", at(f, "o")], 2, "pink"),
    ("offset-string", lambda f: ["run", f["offset_string"], "--out", at(f, "o")], 2, "initial.offset_rad"),
    ("offset-length", lambda f: ["run", f["offset_length"], "--out", at(f, "o")], 2, "initial.offset_rad"),
    ("offset-nan", lambda f: ["run", f["offset_nan"], "--out", at(f, "o")], 2, "initial.offset_rad"),
    ("engine-in-file", lambda f: ["run", f["engine"], "--out", at(f, "o")], 2, "gpu"),
    ("path-name", lambda f: ["run", f["path_name"], "--out", at(f, "o")], 2, "square"),
    ("mass-factors-length", lambda f: ["run", f["mass_factors_length"], "--out", at(f, "o")], 2, "mass_factors"),
    ("mass-factors-negative", lambda f: ["run", f["mass_factors_negative"], "--out", at(f, "o")], 2, "mass_factors"),
    ("payload-times", lambda f: ["run", f["payload_times"], "--out", at(f, "o")], 2, "times_s"),
    ("levant-gain", lambda f: ["run", f["levant_gain"], "--out", at(f, "o")], 2, "L"),
    ("observer-param", lambda f: ["run", f["observer_param"], "--out", at(f, "o")], 2, "order"),
    ("seed-string", lambda f: ["run", f["seed_string"], "--out", at(f, "o")], 2, "seed"),
    ("band-zero", lambda f: ["run", f["band_zero"], "--out", at(f, "o")], 2, "band_rad"),
    ("Ts-below-h", lambda f: ["run", f["sample_time_below_step"], "--out", at(f, "o")], 2, "Ts_s"),
    ("section-is-value", lambda f: ["run", f["section_is_value"], "--out", at(f, "o")], 2, "initial"),
    ("run-duration-negative", lambda f: ["run", str(DO), "--duration", "-1", "--out", at(f, "o")], 2, "--duration"),
    ("run-duration-text", lambda f: ["run", str(DO), "--duration", "abc", "--out", at(f, "o")], 2, "--duration"),
    ("run-engine", lambda f: ["run", str(DO), "--engine", "gpu", "--out", at(f, "o")], 2, "--engine"),
    (
        "run-out-taken",
        lambda f: ["run", str(DO), "--duration", "0.05", "--out", at(f, "taken")],
        2,
        "taken' already exists (pass --force to replace it)",
    ),
    (
        "export-out-taken",
        lambda f: ["export", "--what", "dynamics", "--format", "casadi", "--out", at(f, "taken")],
        2,
        "taken' already exists (pass --force to replace it)",
    ),
    (
        "deploy-out-taken",
        lambda f: ["deploy", str(DO), "--out", at(f, "taken")],
        2,
        "taken' already exists (pass --force to replace it)",
    ),
    ("run-out-file", lambda f: ["run", str(DO), "--duration", "0.05", "--out", at(f, "afile")], 2, "this is a file"),
    ("run-out-proc", lambda f: ["run", str(DO), "--duration", "0.05", "--out", "/proc/x/y", "--quiet"], 2, "cannot"),
    ("bench-workers-0", lambda f: ["bench", "--workers", "0", "--out", at(f, "b")], 2, "--workers"),
    ("bench-workers-neg", lambda f: ["bench", "--workers", "-1", "--out", at(f, "b")], 2, "--workers"),
    ("bench-workers-float", lambda f: ["bench", "--workers", "1.5", "--out", at(f, "b")], 2, "--workers"),
    ("bench-workers-many", lambda f: ["bench", "--workers", "100000", "--out", at(f, "b")], 2, "--workers"),
    (
        "bench-out-taken",
        lambda f: ["bench", "--out", at(f, "taken"), "--duration", "0.05"],
        2,
        "taken' already exists (pass --force to replace it)",
    ),
    (
        "reproduce-out-taken",
        lambda f: ["reproduce", "--quick", "--out", at(f, "taken")],
        2,
        "taken' already exists (pass --force to replace it)",
    ),
    ("bench-out-file", lambda f: ["bench", "--out", at(f, "afile"), "--duration", "0.05"], 2, "this is a file"),
    ("bench-duration-zero", lambda f: ["bench", "--duration", "0", "--out", at(f, "b")], 2, "--duration"),
    ("sweep-n-0", lambda f: ["sweep", str(DO), "--n", "0", "--out", at(f, "s")], 2, "--n"),
    ("sweep-vary-form", lambda f: ["sweep", str(DO), "--n", "2", "--vary", "x", "--out", at(f, "s")], 2, "--vary"),
    (
        "sweep-vary-range",
        lambda f: ["sweep", str(DO), "--n", "2", "--vary", "seed=1:0", "--out", at(f, "s")],
        2,
        "LOW < HIGH",
    ),
    (
        "sweep-vary-key",
        lambda f: ["sweep", str(DO), "--n", "2", "--vary", "plant.nosuch=0:1", "--out", at(f, "s")],
        2,
        "has no key",
    ),
    (
        "sweep-vary-index",
        lambda f: ["sweep", str(DO), "--n", "2", "--vary", "plant.mass_factors.10=0:1", "--out", at(f, "s")],
        2,
        "element 10",
    ),
    ("sweep-lanes", lambda f: ["sweep", str(DO), "--n", "2", "--lanes", "3", "--out", at(f, "s")], 2, "--lanes"),
    ("sweep-histories", lambda f: ["sweep", str(DO), "--n", "2", "--histories", "-1", "--out", at(f, "s")], 2, "hist"),
    (
        "sweep-scheduler-down",
        lambda f: ["sweep", str(DO), "--n", "2", "--scheduler", "tcp://127.0.0.1:9", "--out", at(f, "s")],
        2,
        "no answer",
    ),
    (
        "sweep-scheduler-form",
        lambda f: ["sweep", str(DO), "--n", "2", "--scheduler", "nonsense", "--out", at(f, "s")],
        2,
        "Dask scheduler address",
    ),
    (
        "sweep-workers-and-scheduler",
        lambda f: ["sweep", str(DO), "--n", "2", "--workers", "1", "--scheduler", "tcp://h:1", "--out", at(f, "s")],
        2,
        "not both",
    ),
    ("sweep-out-file", lambda f: ["sweep", str(DO), "--n", "1", "--out", at(f, "afile")], 2, "this is a file"),
    ("sweep-bad-file", lambda f: ["sweep", f["empty"], "--n", "1", "--out", at(f, "s")], 2, "robot.name"),
    ("reference-out-dir", lambda f: ["reference", "--path", "circle", "--out", at(f, "adir")], 2, "this is a folder"),
    (
        "reference-no-joint",
        lambda f: ["reference", "--robot", at(f, "nojoint.urdf"), "--path", "circle", "--out", at(f, "r.csv")],
        2,
        "no movable joint",
    ),
    (
        "reference-missing-urdf",
        lambda f: ["reference", "--robot", at(f, "none.urdf"), "--path", "circle", "--out", at(f, "r.csv")],
        2,
        "does not exist",
    ),
    (
        "reference-broken-urdf",
        lambda f: ["reference", "--robot", at(f, "broken.urdf"), "--path", "circle", "--out", at(f, "r.csv")],
        2,
        "cannot parse",
    ),
    ("reference-path", lambda f: ["reference", "--path", "square", "--out", at(f, "r.csv")], 2, "--path"),
    (
        "reference-robot",
        lambda f: ["reference", "--robot", "nosuch", "--path", "circle", "--out", at(f, "r.csv")],
        2,
        "unknown robot",
    ),
    (
        "reference-tool",
        lambda f: ["reference", "--tool", "nosuchframe", "--path", "circle", "--out", at(f, "r.csv")],
        2,
        "unknown frame",
    ),
    ("reference-dt", lambda f: ["reference", "--path", "circle", "--dt", "0", "--out", at(f, "r.csv")], 2, "--dt"),
    ("animate-missing", lambda f: ["animate", at(f, "none.npz"), "--out", at(f, "a.gif")], 2, "none.npz"),
    (
        "animate-not-result",
        lambda f: ["animate", at(f, "notresult.npz"), "--out", at(f, "a.gif")],
        2,
        "not a simulation",
    ),
    ("animate-truncated", lambda f: ["animate", at(f, "truncated.npz"), "--out", at(f, "a.gif")], 2, "truncated.npz"),
    ("view-missing", lambda f: ["view", at(f, "none.npz"), "--html", at(f, "v.html")], 2, "none.npz"),
    (
        "tune-bounds",
        lambda f: ["tune", str(DO), "--params", "kp", "--budget", "2", "--bounds", "kp", "--out", at(f, "t")],
        2,
        "NAME=LOW:HIGH",
    ),
    (
        "tune-bad-file",
        lambda f: ["tune", f["empty"], "--params", "kp", "--budget", "2", "--out", at(f, "t")],
        2,
        "robot.name",
    ),
    (
        "tune-bounds-name",
        lambda f: ["tune", str(DO), "--params", "kp", "--budget", "2", "--bounds", "kq=1:2", "--out", at(f, "t")],
        2,
        "--bounds = ['kq']",
    ),
    (
        "tune-budget",
        lambda f: ["tune", str(DO), "--params", "kp", "--budget", "1", "--out", at(f, "t")],
        2,
        "--budget = 1",
    ),
    ("export-robot", lambda f: ["export", "--robot", "nosuch", "--out", at(f, "e")], 2, "unknown robot"),
    ("reproduce-workers", lambda f: ["reproduce", "--workers", "0", "--out", at(f, "p")], 2, "--workers"),
    ("check-robot", lambda f: ["check", "nosuch"], 2, "unknown robot"),
    ("no-command", lambda f: [], 2, "usage"),
    ("unknown-command", lambda f: ["fly"], 2, "invalid choice"),
]


def _cli(argv: list[str], capsys) -> tuple[int, str]:
    try:
        code = main(argv)
    except SystemExit as exc:  # argparse
        code = int(exc.code or 0)
    captured = capsys.readouterr()
    return code, captured.out + captured.err


def test_the_catalogue_is_large_enough():
    assert len(CLI_CASES) + len(API_CASES) >= 60
    assert len({c[0] for c in CLI_CASES}) == len(CLI_CASES)


@pytest.mark.parametrize("case", CLI_CASES, ids=[c[0] for c in CLI_CASES])
def test_bad_invocation(case, files, capsys, tmp_path):
    _, build, code, fragment = case
    got, output = _cli(build(files), capsys)
    assert got == code, output
    assert fragment in output, output
    assert "Traceback" not in output
    assert not [p for p in tmp_path.rglob("*") if re.search(r"\.part", p.name)]


def _scenario(**overrides):
    return load_scenario(DO).with_overrides({"duration_s": 0.05, **overrides})


def _built():
    return _scenario().build()


def _simulate(**kw):
    from sensorless_ctrl import simulate

    b = _built()
    args = {"duration_s": 0.05, **kw}
    return simulate(b.plant, b.observer, b.controller, b.reference, **args)


def _nan_q0():
    b = _built()
    q0 = b.q0.copy()
    q0[0] = np.nan
    return _simulate(q0=q0)


def _load_result(tmp):
    from sensorless_ctrl.simulate import SimulationResult

    return SimulationResult.load(tmp / "nothing.npz")


def _sweep(**kw):
    from sensorless_ctrl.sweep import run_sweep

    return run_sweep([_scenario()], kw.pop("out"), show_progress=False, **kw)


def _controller(**kw):
    from sensorless_ctrl.controllers import SuperTwisting
    from sensorless_ctrl.robot import load_robot

    return SuperTwisting(load_robot("catalyst5"), 1e-4, **kw)


def _levant(**kw):
    from sensorless_ctrl.observers import LevantDifferentiator
    from sensorless_ctrl.robot import load_robot

    return LevantDifferentiator(load_robot("catalyst5"), 1e-4, **kw)


API_CASES = [
    (
        "load_robot-unknown",
        lambda t: __import__("sensorless_ctrl").load_robot("nosuch"),
        errors.UnknownNameError,
        "unknown robot",
    ),
    ("simulate-nan-q0", lambda t: _nan_q0(), errors.InvalidParameterError, "q0"),
    ("simulate-past-reference", lambda t: _simulate(duration_s=5.0), errors.InvalidParameterError, "duration_s"),
    ("simulate-bad-step", lambda t: _simulate(h_s=-1.0), errors.InvalidParameterError, "h_s"),
    (
        "reference-outside-span",
        lambda t: _built().reference.coordinates(np.array([100.0])),
        errors.InvalidParameterError,
        "t_s",
    ),
    ("controller-saturate", lambda t: _controller(saturate="false"), errors.InvalidParameterError, "saturate"),
    ("levant-negative-L", lambda t: _levant(L=-1.0), errors.InvalidParameterError, "L"),
    ("result-load-missing", _load_result, errors.ResultFileError, "nothing.npz"),
    ("override-unknown-key", lambda t: _scenario(**{"plant.nosuch": 1}), errors.ScenarioError, "nosuch"),
    ("sweep-n-zero", lambda t: _sweep(out=t / "s", n=0), errors.InvalidParameterError, "n = 0"),
    ("sweep-workers-zero", lambda t: _sweep(out=t / "s", n=1, workers=0), errors.InvalidParameterError, "workers"),
    (
        "bench-workers-zero",
        lambda t: __import__("sensorless_ctrl.study.bench").study.bench.run_bench(t / "b", workers=0),
        errors.InvalidParameterError,
        "workers",
    ),
    (
        "check-scheduler",
        lambda t: __import__("sensorless_ctrl.sweep").sweep.check_scheduler("tcp://127.0.0.1:9"),
        errors.InvalidParameterError,
        "no answer",
    ),
]


@pytest.mark.parametrize("case", API_CASES, ids=[c[0] for c in API_CASES])
def test_bad_call(case, tmp_path):
    _, call, exc_type, fragment = case
    with pytest.raises(exc_type) as info:
        call(tmp_path)
    assert fragment in str(info.value)
    assert not [p for p in tmp_path.rglob("*") if re.search(r"\.part", p.name)]


# ------------------------------------------------ the newer commands: damaged results, degenerate arms
ONE_REVOLUTE_URDF = """<robot name="one_rev">
  <link name="base"/>
  <link name="l1"><inertial><origin xyz="0.2 0 0"/><mass value="1.0"/>
    <inertia ixx="0.01" iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial></link>
  <joint name="j1" type="revolute"><parent link="base"/><child link="l1"/><axis xyz="0 0 1"/>
    <limit lower="-3" upper="3" effort="50" velocity="3"/></joint>
</robot>
"""
ONE_PRISMATIC_URDF = ONE_REVOLUTE_URDF.replace('type="revolute"', 'type="prismatic"').replace("one_rev", "one_pri")
DATA = Path(__file__).parent / "data"


@pytest.fixture(scope="module")
def damaged(tmp_path_factory):
    """A saved run and damaged copies of it, URDFs of degenerate arms, and a run of another robot."""
    import json

    folder = tmp_path_factory.mktemp("damaged")
    assert main(["run", str(STA), "--out", str(folder / "run"), "--duration", "0.05", "--quiet", "--no-figures"]) == 0
    good = folder / "run" / "result.npz"
    with np.load(good, allow_pickle=False) as z:
        data = dict(z)
    meta = json.loads(str(data["meta"]))

    def save(name, **changes):
        np.savez(folder / name, **{**data, **changes})

    save("nan.npz", q=np.full_like(data["q"], np.nan))
    save("meta_list.npz", meta=np.array(json.dumps([1, 2, 3])))
    save("short_t.npz", t_s=data["t_s"][:10])
    save("moved.npz", meta=np.array(json.dumps({**meta, "robot": "mycat", "robot_source": "/nowhere/mycat.urdf"})))
    (folder / "csv.npz").write_text("t,q1\n0,0.1\n")
    (folder / "one_rev.urdf").write_text(ONE_REVOLUTE_URDF)
    (folder / "one_pri.urdf").write_text(ONE_PRISMATIC_URDF)
    text = (DATA / "arm3_revolute.urdf").read_text()
    (folder / "no_inertia.urdf").write_text(re.sub(r"<inertial>.*?</inertial>", "", text, flags=re.S))
    arm3 = DATA / "arm3_revolute.urdf"
    other = f'duration_s = 0.05\n[robot]\nname = "{arm3}"\n[observer]\nname = "levant"\n'
    other += '[controller]\nname = "super_twisting"\n'
    (folder / "arm3.toml").write_text(other)
    arm3_run = ["run", str(folder / "arm3.toml"), "--out", str(folder / "arm3"), "--duration", "0.05", "--quiet"]
    assert main([*arm3_run, "--no-figures"]) == 0  # the fixture's runs are read, not looked at
    diverging = _edit(DO_TEXT, 'name = "velocity_sensor"', 'name = "levant"')
    diverging = _edit(diverging, "duration_s = 10.0", "duration_s = 0.3")
    (folder / "diverging.toml").write_text(diverging)  # DO-CTC's Kv = 900 on the differentiator diverges
    (folder / "foreign").mkdir()
    (folder / "foreign" / "thesis.tex").write_text("mine")
    return folder


def _in(d: Path, name: str) -> str:
    return str(d / name)


# (id, argv builder, exit code, fragment of the output)
NEWER_CASES = [
    ("animate-nan", lambda d: ["animate", _in(d, "nan.npz"), "--out", _in(d, "a.gif")], 2, "non-finite values in q"),
    ("view-nan", lambda d: ["view", _in(d, "nan.npz"), "--html", _in(d, "a.html")], 2, "non-finite values in q"),
    ("animate-meta-list", lambda d: ["animate", _in(d, "meta_list.npz"), "--out", _in(d, "a.gif")], 2, "JSON list"),
    ("animate-short-t", lambda d: ["animate", _in(d, "short_t.npz"), "--out", _in(d, "a.gif")], 2, "rows for 10"),
    ("animate-csv", lambda d: ["animate", _in(d, "csv.npz"), "--out", _in(d, "a.gif")], 2, "a text file (a CSV?"),
    ("animate-folder", lambda d: ["animate", str(d), "--out", _in(d, "a.gif")], 2, "is a folder"),
    ("animate-moved", lambda d: ["animate", _in(d, "moved.npz"), "--out", _in(d, "a.gif")], 2, "--robot NAME|URDF"),
    (
        "animate-two-robots",
        lambda d: ["animate", _in(d, "run/result.npz"), _in(d, "arm3/result.npz"), "--out", _in(d, "a.gif")],
        2,
        "arm3/result.npz: the result",
    ),
    (
        "animate-fps",
        lambda d: ["animate", _in(d, "run/result.npz"), "--out", _in(d, "a.gif"), "--fps", "0.001"],
        2,
        "--fps = 0.001",
    ),
    (
        "animate-max-frames-0",
        lambda d: ["animate", _in(d, "run/result.npz"), "--out", _in(d, "a.gif"), "--max-frames", "0"],
        2,
        "--max-frames = 0",
    ),
    (
        "animate-max-frames-neg",
        lambda d: ["animate", _in(d, "run/result.npz"), "--out", _in(d, "a.gif"), "--max-frames", "-1"],
        2,
        "--max-frames = -1",
    ),
    (
        "animate-tool-alone",
        lambda d: ["animate", _in(d, "run/result.npz"), "--out", _in(d, "a.gif"), "--tool", "nosuchframe"],
        2,
        "unknown frame 'nosuchframe'",
    ),
    (
        "view-tool-alone",
        lambda d: ["view", _in(d, "run/result.npz"), "--html", _in(d, "a.html"), "--tool", "nosuchframe"],
        2,
        "unknown frame 'nosuchframe'",
    ),
    ("view-port-high", lambda d: ["view", _in(d, "run/result.npz"), "--port", "70000"], 2, "--port = 70000"),
    ("view-port-negative", lambda d: ["view", _in(d, "run/result.npz"), "--port", "-1"], 2, "--port = -1"),
    ("view-html-suffix", lambda d: ["view", _in(d, "run/result.npz"), "--html", _in(d, "x.txt")], 2, "--html ="),
    ("check-one-revolute", lambda d: ["check", _in(d, "one_rev.urdf")], 1, "positional rank 1"),
    ("check-one-prismatic", lambda d: ["check", _in(d, "one_pri.urdf")], 1, "positional rank 1"),
    ("check-tool-on-link1", lambda d: ["check", "catalyst5", "--tool", "link1"], 1, "positional rank 0"),
    (
        "reference-tool-on-link1",
        lambda d: ["reference", "--robot", "catalyst5", "--tool", "link1", "--path", "circle", "--out", _in(d, "r")],
        2,
        "positional rank 0",
    ),
    ("check-no-inertia", lambda d: ["check", _in(d, "no_inertia.urdf")], 1, "move no mass"),
    ("check-folder", lambda d: ["check", str(d)], 2, "is a folder, not a URDF"),
    ("check-missing-urdf", lambda d: ["check", _in(d, "missing.urdf")], 2, "does not exist"),
    ("check-duration-huge", lambda d: ["check", "catalyst5", "--duration", "1e9"], 2, "--duration = 1000000000.0"),
    ("check-duration-tiny", lambda d: ["check", "catalyst5", "--duration", "1e-6"], 2, "a run of at least 0.2 s"),
    ("export-dt", lambda d: ["export", "--dt", "1e9", "--out", _in(d, "e")], 2, "--dt = 1000000000.0"),
    ("export-what", lambda d: ["export", "--what", "nothing", "--out", _in(d, "e")], 2, "--what = 'nothing'"),
    ("schema-no-folder", lambda d: ["schema", "--out", _in(d, "no/such/s.json")], 2, "a file in an existing folder"),
    (
        "reference-dt",
        lambda d: ["reference", "--path", "circle", "--duration", "1", "--dt", "1e9", "--out", _in(d, "r.csv")],
        2,
        "at most half the duration",
    ),
    (
        "sweep-histories",
        lambda d: ["sweep", str(STA), "--n", "1", "--duration", "0.01", "--histories", "1000000", "--out", _in(d, "s")],
        2,
        "at most the 101 samples",
    ),
    (
        "sweep-foreign-folder",
        lambda d: ["sweep", str(STA), "--n", "1", "--duration", "0.01", "--out", _in(d, "foreign")],
        2,
        "it holds other files (thesis.tex)",
    ),
    (
        "sweep-all-failed",
        lambda d: ["sweep", _in(d, "diverging.toml"), "--n", "2", "--workers", "1", "--quiet", "--out", _in(d, "sf")],
        1,
        "every run failed; the first",
    ),
]


@pytest.mark.parametrize("case", NEWER_CASES, ids=[c[0] for c in NEWER_CASES])
def test_newer_commands_refuse_clearly(case, damaged, capsys):
    _, build, code, fragment = case
    got, output = _cli(build(damaged), capsys)
    assert got == code, output
    assert fragment in output, output
    assert "Traceback" not in output
    assert not (damaged / "a.gif").exists() and not (damaged / "a.html").exists()
    assert (damaged / "foreign" / "thesis.tex").read_text() == "mine"  # nothing written into a stranger's folder


def test_export_refuses_bad_formats_and_a_file_as_its_folder(tmp_path):
    from sensorless_ctrl.controllers import SuperTwisting
    from sensorless_ctrl.robot import load_robot
    from sensorless_ctrl.symbolic import export_law

    law = SuperTwisting(load_robot("catalyst5"), 1e-4)
    with pytest.raises(errors.InvalidParameterError, match="format"):
        export_law(law, tmp_path / "x", formats=("pdf",))
    (tmp_path / "afile").write_text("")
    with pytest.raises(errors.InvalidParameterError, match="a folder; this is a file"):
        export_law(law, tmp_path / "afile", formats=("casadi",))
    assert not (tmp_path / "x").exists() or not list((tmp_path / "x").iterdir())


def test_two_writers_of_one_output_folder(tmp_path):
    """Two ``run`` started together on one ``--out``: one fails clearly, the other's output is whole.

    ``tune``, ``export`` and ``deploy`` share the staging code (``staged_output``), whose refusal of
    a folder that appeared meanwhile is tested on its own below.
    """
    import subprocess
    import sys

    from sensorless_ctrl.simulate import SimulationResult

    out = tmp_path / "out"
    argv = [sys.executable, "-m", "sensorless_ctrl.cli", "run", str(STA), "--out", str(out), "--duration", "0.05"]
    procs = [subprocess.Popen([*argv, "--quiet"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)]
    procs.append(subprocess.Popen([*argv, "--quiet"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True))
    results = [(p.wait(timeout=300), p.stderr.read()) for p in procs]
    codes = sorted(code for code, _ in results)
    assert codes == [0, 2], results
    message = next(err for code, err in results if code == 2)
    assert "--out" in message and "pass --force" in message and "Traceback" not in message
    assert len(SimulationResult.load(out / "result.npz").t_s) == 501
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]  # no staging folder left


def test_a_commit_refuses_a_folder_that_appeared_meanwhile(tmp_path):
    from sensorless_ctrl.outputs import staged_output

    out = tmp_path / "out"

    def race():
        with staged_output(out, force=False) as tmp:
            (tmp / "mine.txt").write_text("this run")
            out.mkdir()  # another command's output appears while this one works
            (out / "theirs.txt").write_text("the other run")

    with pytest.raises(errors.InvalidParameterError, match="another command wrote it"):
        race()
    assert [p.name for p in out.iterdir()] == ["theirs.txt"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]
    with staged_output(out, force=True) as tmp:  # --force replaces it
        (tmp / "mine.txt").write_text("this run")
    assert [p.name for p in out.iterdir()] == ["mine.txt"]


@pytest.mark.parametrize("out", [".", "..", "./", "here/.."])
def test_the_current_folder_or_one_holding_it_is_never_an_output(out, tmp_path, monkeypatch, capsys):
    """``run --out . --force`` failed on an empty name; it must refuse, since --force replaces the output folder."""
    here = tmp_path / "work" / "here"
    here.mkdir(parents=True)
    (here / "keep.txt").write_text("mine")
    monkeypatch.chdir(here)
    got, output = _cli(["run", str(DO), "--duration", "0.05", "--out", out, "--force", "--quiet"], capsys)
    assert got == 2 and "not the current folder or one that holds it" in output and "Traceback" not in output
    assert (here / "keep.txt").read_text() == "mine" and sorted(p.name for p in tmp_path.rglob("*")) == [
        "here", "keep.txt", "work",
    ]  # fmt: skip


def test_a_task_space_gain_of_the_wrong_length_speaks_of_task_axes_and_plugins_of_strings():
    from sensorless_ctrl.controllers.task_space import TaskSpaceSuperTwisting
    from sensorless_ctrl.errors import InvalidParameterError, ScenarioError
    from sensorless_ctrl.robot import load_robot
    from sensorless_ctrl.scenario import Scenario

    with pytest.raises(InvalidParameterError, match=r"the 3 task axes \(x, y, z\)") as exc:
        TaskSpaceSuperTwisting(load_robot("catalyst5"), 1e-4, a=[1.0, 2.0])
    assert "joints" not in str(exc.value)
    with pytest.raises(ScenarioError, match="expected a list of strings"):
        Scenario.from_dict({"plugins": [1, 2]})


def test_a_law_returning_the_wrong_number_of_torques_is_named_not_broadcast():
    """A controller returning nv + 1 torques failed inside the plant with a broadcast error."""
    import sensorless_ctrl as sc

    class TooMany(sc.Controller):
        scaled_defaults: dict = {}  # noqa: RUF012

        def update(self, ops, state, t_s, q_hat, v_hat, qd, dqd, ddqd):
            return state, ops.concat(0.0 * v_hat, 0.0 * v_hat[:1])

    built = _built()
    law = TooMany(built.robot, built.controller.dt_s)
    run = sc.Run(built.plant, built.observer, law, built.reference, 0.01, built.q0, None, 1, 1e-4, 1e-4)
    with pytest.raises(errors.InvalidParameterError, match=r"TooMany torque.*5 values, one per joint") as exc:
        sc.run_on_engine("python", run)
    assert "(6,)" in str(exc.value)


def test_a_task_space_law_on_a_frame_the_joints_do_not_move_is_refused():
    """base_link never moves: Λ⁻¹ = 0 and the damping proportional to its trace too (LinAlgError)."""
    from sensorless_ctrl.controllers.task_space import TaskSpaceSuperTwisting
    from sensorless_ctrl.robot import load_robot

    robot = load_robot("catalyst5")
    base = robot.model.frames[1].name  # the first frame after the universe: the fixed base
    with pytest.raises(errors.InvalidParameterError, match="a frame the joints move") as exc:
        TaskSpaceSuperTwisting(robot, 1e-4, frame=base)
    assert exc.value.name == "frame"
    TaskSpaceSuperTwisting(robot, 1e-4)  # the tool frame moves


def test_a_one_joint_arms_jacobian_is_six_by_one(tmp_path):
    """Pinocchio gives a one-joint arm's frame Jacobian as a vector: the backend keeps it 6 × nv."""
    from sensorless_ctrl.backend import NumpyBackend
    from sensorless_ctrl.robot import load_robot

    urdf = tmp_path / "pendulum.urdf"
    urdf.write_text(
        '<robot name="pendulum"><link name="base"/>'
        '<link name="arm"><inertial><mass value="1"/><origin xyz="0 0 0.25"/>'
        '<inertia ixx="0.01" iyy="0.01" izz="0.001" ixy="0" ixz="0" iyz="0"/></inertial></link>'
        '<link name="tip"/>'
        '<joint name="j1" type="revolute"><parent link="base"/><child link="arm"/><axis xyz="0 1 0"/>'
        '<limit lower="-3" upper="3" effort="10" velocity="5"/></joint>'
        '<joint name="tip_joint" type="fixed"><parent link="arm"/><child link="tip"/><origin xyz="0 0 0.5"/></joint>'
        "</robot>"
    )
    robot = load_robot(urdf)
    ops = NumpyBackend(robot)
    q = np.array([0.3])
    J = ops.frame_jacobian(q)
    assert J.shape == (6, 1) and robot.model.nv == 1
    eps = 1e-7  # the tool's linear velocity by a central difference of its position
    dp = (ops.frame_position(q + eps) - ops.frame_position(q - eps)) / (2 * eps)
    np.testing.assert_allclose(J[:3, 0], dp, atol=1e-7)


@pytest.mark.parametrize("engine", ["python", "compiled"])
def test_a_diverged_run_keeps_its_history_marked_diverged_and_exits_2(engine, tmp_path, capsys):
    """DO-CTC's Kv = 900 on the Levant differentiator diverges at 0.14 s: the folder holds what it simulated."""
    scenario = tmp_path / "diverging.toml"
    text = _edit(_edit(DO_TEXT, 'name = "velocity_sensor"', 'name = "levant"'), "duration_s = 10.0", "duration_s = 0.3")
    scenario.write_text(text)
    out = tmp_path / "run"
    assert main(["run", str(scenario), "--out", str(out), "--engine", engine, "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "diverged at t = " in err and "the fastest joint" in err and f"kept in {out}" in err
    doc = json.loads((out / "diverged.json").read_text())
    assert doc["diverged"] and 0 < doc["last_good_s"] < doc["time_s"] < 0.3
    assert doc["samples"] == round(doc["last_good_s"] / 1e-4) + 1
    result = SimulationResult.load(out / "result.npz")
    assert result.meta["diverged"] and result.t_s[-1] == doc["last_good_s"]
    assert np.isfinite(result.q).all()
    fastest = doc["fastest_joint"]
    assert fastest["speed_rad_s"] == pytest.approx(np.abs(result.v[-1]).max())
    assert fastest["number"] == int(np.argmax(np.abs(result.v[-1]))) + 1
    assert json.loads((out / "metrics.json").read_text())["diverged"]["time_s"] == doc["time_s"]
    assert sorted(p.name for p in (out / "figures").iterdir()) == sorted(f"{k}.png" for k in SimulationResult.PLOTS)
    assert not list(tmp_path.glob(".run.partial-*"))
