"""The deployed C controller on bad inputs: refused with a fault code, a safe torque, and its state kept.

The package is driven through ctypes (:class:`~sensorless_ctrl.deploy_checks.CPackage`, the same
``controller.c`` and ``laws.c`` as ``replay``). References:

* the safe gravity torque against Pinocchio's ``computeGeneralizedGravity`` on the controller's
  nominal model, at the estimate the package reports, clipped at the effort limits;
* "the state is not corrupted" against a second run of the package in which the refused sample is
  simply left out: every torque after it is the same, bit for bit;
* the recorded run of the compiled engine (the same traced laws): the clean samples before a fault
  equal it exactly.

Tool checks (gcc and clang with -Werror, cppcheck, the sanitizers, libFuzzer) skip when the tool
is missing; ``.ci/run`` installs them.
"""

import shutil
import subprocess
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from sensorless_ctrl.cli import main
from sensorless_ctrl.deploy import deploy, replay, run_loop
from sensorless_ctrl.deploy_checks import (
    FAULTS,
    CPackage,
    fuzz,
    has_libfuzzer,
    run_cppcheck,
    sanitized_replay,
    stack_usage,
    strict_build,
)
from sensorless_ctrl.errors import InvalidParameterError, SensorlessCtrlError
from sensorless_ctrl.scenario import PAPER_SCENARIO_DIR, Scenario, load_scenario
from sensorless_ctrl.symbolic.export import c_compiler

DATA = Path(__file__).parent / "data"
STA = PAPER_SCENARIO_DIR / "paper_geometry_circle_super_twisting.toml"
DO = PAPER_SCENARIO_DIR / "paper_geometry_circle_do_ctc.toml"

pytestmark = pytest.mark.skipif(c_compiler() is None, reason="no C compiler")


def _continuous_arm() -> Scenario:
    return Scenario.from_dict(
        {
            "duration_s": 0.05,
            "robot": {"name": str(DATA / "arm3_continuous.urdf")},
            "plant": {"noise": {"amplitude": 1e-4}},
            "reference": {"path": "circle"},
            "observer": {"name": "levant"},
            "controller": {"name": "super_twisting"},
        }
    )


@pytest.fixture(scope="module")
def packages(tmp_path_factory):
    """The paper's super-twisting + Levant and DO-CTC, and the continuous-joint arm: 0.05 s recordings."""
    root = tmp_path_factory.mktemp("pkgs")
    out = {}
    for name, scenario in (("sta", STA), ("do", DO), ("arm3", _continuous_arm())):
        out[name] = deploy(scenario, root / name, record_s=0.05, timing_steps=20_000).folder
    return out


def _rows(folder: Path, nq: int, nv: int) -> dict[str, np.ndarray]:
    raw = (folder / "recording.bin").read_bytes()[88:]
    rows = np.frombuffer(raw, dtype=np.float64).reshape(-1, 1 + 2 * nq + 4 * nv)
    cuts = np.cumsum([1, nq, nv, nq, nv, nv, nv])
    names = ("t", "y", "yv", "qr", "dqr", "ddqr", "tau")
    parts = np.split(rows, cuts[:-1], axis=1)
    return {n: (p[:, 0] if n == "t" else p) for n, p in zip(names, parts)}


def _drive(pkg: CPackage, rec: dict[str, np.ndarray], samples, change=None, **config):
    """ctrl_step over ``samples`` (indices of the recording); ``change(k, inputs)`` may alter sample k's inputs."""
    velocity = pkg.info["reads_velocity"]
    assert pkg.init(rec["y"][0], rec["yv"][0] if velocity else None, **config) == 0
    out = []
    for k in samples:
        inputs = {
            "t": rec["t"][k],
            "q": rec["y"][k].copy(),
            "v": rec["yv"][k].copy() if velocity else None,
            "q_ref": rec["qr"][k].copy(),
            "dq_ref": rec["dqr"][k].copy(),
            "ddq_ref": rec["ddqr"][k].copy(),
        }
        if change is not None:
            change(k, inputs)
        before = (pkg.q_hat, pkg.v_hat)
        status, tau = pkg.step(**inputs)
        out.append((k, status, tau, before, pkg.fault_joint))
    return out


def _gravity(folder: Path, q: np.ndarray) -> np.ndarray:
    """Pinocchio's gravity torque of the controller's nominal model at q, clipped at the effort limits."""
    built = load_scenario(STA if folder.name == "sta" else DO).build()
    model = built.controller.robot.model
    g = pin.computeGeneralizedGravity(model, model.createData(), q)
    limit = built.plant.robot.effort_limit
    return np.clip(g, -limit, limit)


FAULT_CASES = {
    "nan-measurement": ("measurement", 1, lambda i: i["q"].__setitem__(1, np.nan)),
    "inf-reference": ("reference", 3, lambda i: i["ddq_ref"].__setitem__(3, np.inf)),
    "position-jump": ("jump", 2, lambda i: i["q"].__setitem__(2, i["q"][2] + 0.05)),
    "reference-beyond-limit": ("reference", 1, lambda i: i["q_ref"].__setitem__(1, 2.5)),
    "time-not-advancing": ("time", -1, lambda i: i.__setitem__("t", 0.0)),
    "nan-time": ("time", -1, lambda i: i.__setitem__("t", np.nan)),
    "null-reference": ("argument", -1, lambda i: i.__setitem__("dq_ref", None)),
}


@pytest.mark.parametrize("case", list(FAULT_CASES))
def test_a_bad_sample_is_refused_with_its_fault_the_gravity_torque_and_the_state_kept(packages, case):
    folder = packages["sta"]
    pkg = CPackage(folder)
    rec = _rows(folder, pkg.nq, pkg.nv)
    fault, joint, change = FAULT_CASES[case]
    bad = 40
    samples = range(0, 120)

    def at_bad(k, inputs):
        if k == bad:
            change(inputs)

    faulted = _drive(pkg, rec, samples, at_bad)
    for k, status, tau, _, _ in faulted[:bad]:  # before: the compiled engine's torques, exactly
        assert status == 0 and np.array_equal(tau, rec["tau"][k]), k
    k, status, tau, (q_hat, _), fault_joint = faulted[bad]
    assert status == FAULTS[fault] and pkg.faults(status) == [fault]
    assert fault_joint == joint
    assert np.all(np.isfinite(tau))
    np.testing.assert_allclose(tau, _gravity(folder, q_hat), rtol=1e-12, atol=1e-12)
    assert not np.array_equal(q_hat, np.zeros_like(q_hat))
    # The state is the one before the refused sample: the rest equals a run that never saw it.
    skipped = _drive(CPackage(folder), rec, [k for k in samples if k != bad])
    after = [row for row in faulted if row[0] != bad]
    assert len(after) == len(skipped)
    for (k1, s1, tau1, _, _), (k2, s2, tau2, _, _) in zip(after, skipped):
        assert k1 == k2 and s1 == s2 == 0 and np.array_equal(tau1, tau2), k1


def test_the_safe_torque_modes_and_the_limit_of_refused_samples(packages):
    folder = packages["sta"]
    pkg = CPackage(folder)
    rec = _rows(folder, pkg.nq, pkg.nv)
    nan_from_20 = lambda k, i: i["q"].__setitem__(0, np.nan) if k >= 20 else None  # noqa: E731
    held = _drive(pkg, rec, range(40), nan_from_20, safe_torque="hold", max_missed=5)
    last_good = held[19][2]
    for k, status, tau, _, _ in held[20:26]:  # refused, the last accepted torque held
        assert status == FAULTS["measurement"] and np.array_equal(tau, last_good), k
    for k, status, tau, _, _ in held[26:]:  # more than max_missed in a row: ctrl_init required
        assert status & FAULTS["not_ready"] and np.array_equal(tau, last_good), k
    status, _ = pkg.step(rec["t"][40], rec["y"][40], None, rec["qr"][40], rec["dqr"][40], rec["ddqr"][40])
    assert status == FAULTS["not_ready"]  # valid inputs do not revive it
    assert pkg.init(rec["y"][41]) == 0  # ctrl_init does
    status, tau = pkg.step(rec["t"][41], rec["y"][41], None, rec["qr"][41], rec["dqr"][41], rec["ddqr"][41])
    assert status == 0 and np.all(np.isfinite(tau)) and np.any(tau != 0)
    zero = _drive(pkg, rec, range(25), nan_from_20, safe_torque="zero")
    assert all(np.array_equal(tau, np.zeros(pkg.nv)) for _, _, tau, _, _ in zero[20:])
    # A refused ctrl_init leaves the controller not ready, with a zero torque.
    assert pkg.init(np.full(pkg.nq, np.nan)) == FAULTS["measurement"]
    status, tau = pkg.step(rec["t"][0], rec["y"][0], None, rec["qr"][0], rec["dqr"][0], rec["ddqr"][0])
    assert status == FAULTS["not_ready"] and np.array_equal(tau, np.zeros(pkg.nv))
    assert pkg.init(rec["y"][0], safe_torque=7) == FAULTS["argument"]  # a configuration out of range


def test_a_velocity_sensor_that_reads_nan_or_too_fast_is_refused(packages):
    folder = packages["do"]
    pkg = CPackage(folder)
    rec = _rows(folder, pkg.nq, pkg.nv)
    top = pkg.config().max_speed[3]
    sensor = load_scenario(DO).build().plant.velocity_noise
    assert sensor.kind == "uniform" and sensor.quantization == 0
    assert top == pytest.approx(1.5 * 3.67 + 2 * sensor.amplitude)  # the Catalyst's speed limit, the sensor's bound
    cases = {10: ("measurement", np.nan), 20: ("jump", 2 * top)}

    def change(k, inputs):
        if k in cases:
            inputs["v"][3] = cases[k][1]

    for k, status, tau, _, joint in _drive(pkg, rec, range(30), change):
        assert np.all(np.isfinite(tau))
        if k in cases:
            assert pkg.faults(status) == [cases[k][0]] and joint == 3, k
        else:
            assert status == 0, k


def test_a_continuous_joint_is_checked_on_the_circle(packages):
    folder = packages["arm3"]
    pkg = CPackage(folder)
    rec = _rows(folder, pkg.nq, pkg.nv)
    assert pkg.info["safety"]["pair"] == [1, 0, 0]  # the waist is (cos, sin) at q[0:2]
    q0 = rec["y"][0].copy()
    near = np.pi - 2e-4
    q0[:2] = np.cos(near), np.sin(near)
    args = (rec["qr"][0], rec["dqr"][0], rec["ddqr"][0])
    assert pkg.init(q0) == 0
    q1 = q0.copy()
    q1[:2] = np.cos(-near), np.sin(-near)  # 4e-4 rad across ±π: a small step on the circle
    status, _ = pkg.step(rec["t"][0], q1, None, *args)
    assert status == 0
    q2 = q1.copy()
    q2[:2] = np.cos(-near + 0.3), np.sin(-near + 0.3)  # 0.3 rad in one sample: a jump
    status, _ = pkg.step(rec["t"][1], q2, None, *args)
    assert status == FAULTS["jump"] and pkg.fault_joint == 0
    q3 = q1.copy()
    q3[:2] *= 1.01  # not a (cos, sin) pair
    status, _ = pkg.step(rec["t"][1], q3, None, *args)
    assert status == FAULTS["measurement"] and pkg.fault_joint == 0


def _damaged(folder: Path, tmp_path: Path, k: int, column: int, value: float) -> Path:
    data = bytearray((folder / "recording.bin").read_bytes())
    pkg = CPackage(folder)
    row = 1 + 2 * pkg.nq + 4 * pkg.nv
    at = 88 + 8 * (k * row + column)
    data[at : at + 8] = np.float64(value).tobytes()
    path = tmp_path / "damaged.bin"
    path.write_bytes(bytes(data))
    return path


def test_replay_exits_non_zero_on_a_recording_whose_measurements_turn_nan(packages, tmp_path):
    folder = packages["sta"]
    nan = _damaged(folder, tmp_path, 7, 1 + 1, np.nan)  # y of joint 2 at sample 7
    with pytest.raises(SensorlessCtrlError, match=r"refused 1 of 501 samples.*sample 7 .*not finite.*joint 2"):
        replay(folder, nan)
    proc = subprocess.run([str(folder / "replay"), str(nan)], capture_output=True, text=True, check=False)
    assert proc.returncode == 3 and proc.stdout.split()[-2:] == ["refused", "1"]
    assert "safe torque" in proc.stderr
    outside = _damaged(folder, tmp_path, 9, 1 + 2 * 5 + 1, 3.0)  # q_ref of joint 2 beyond its 1.92 rad limit
    with pytest.raises(SensorlessCtrlError, match=r"sample 9 .*outside the joint limits.*joint 2"):
        replay(folder, outside)
    assert replay(folder).samples == 501  # the package's own recording replays


def test_deploy_states_its_checks_and_measured_bounds(packages, capsys, tmp_path):
    folder = packages["sta"]
    readme = (folder / "README.md").read_text()
    info = CPackage(folder).info
    stack = info["measured"]["stack"]
    assert stack["path"][0] == "ctrl_step" and 0 < stack["bytes"] < 65536 and stack["bounded"]
    assert stack == stack_usage(folder).as_dict()  # measured again: the same call graph
    assert f"**{stack['bytes']} bytes**" in readme
    t = info["measured"]["timing"]
    assert t["steps"] == 20_000 and 0 < t["median_us"] <= t["p999_us"] <= t["max_us"]
    assert f"**{t['p999_us']:.2f}**" in readme
    assert "CTRL_E_JUMP" in readme and "CTRL_SAFE_GRAVITY" in readme
    out = tmp_path / "zero"
    argv = ["deploy", str(STA), "--out", str(out), "--record-s", "0.02", "--timing-steps", "0"]
    assert main([*argv, "--safe-torque", "zero", "--max-missed", "3"]) == 0
    printed = capsys.readouterr().out
    assert "returns the zero torque" in printed
    header = (out / "controller.h").read_text()
    assert "#define CTRL_SAFE_DEFAULT 2" in header
    assert CPackage(out).config().max_missed == 3
    with pytest.raises(SystemExit):
        main([*argv, "--max-missed", "-1", "--force"])
    assert "whole number >= 0" in capsys.readouterr().err
    with pytest.raises(InvalidParameterError, match="speed_margin"):
        deploy(STA, tmp_path / "x", speed_margin=0.5)
    with pytest.raises(InvalidParameterError, match="safe_torque"):
        deploy(STA, tmp_path / "y", safe_torque="brake")


@pytest.mark.parametrize("compiler", ["gcc", "clang"])
def test_the_packages_build_with_warnings_as_errors(packages, compiler):
    if shutil.which(compiler) is None:
        pytest.skip(f"{compiler} is not installed")
    for folder in packages.values():
        strict_build(folder, compiler)


def test_the_warnings_check_can_fail(packages, tmp_path):
    if shutil.which("gcc") is None:
        pytest.skip("gcc is not installed")
    broken = tmp_path / "broken"
    shutil.copytree(packages["sta"], broken)
    source = broken / "controller.c"
    source.write_text(source.read_text().replace("int fault = 0, joint = -1;", "int fault = 0, joint = -1, idle;"))
    with pytest.raises(SensorlessCtrlError, match="unused variable"):
        strict_build(broken, "gcc")


def test_cppcheck_reports_nothing(packages):
    if shutil.which("cppcheck") is None:
        pytest.skip("cppcheck is not installed")
    for folder in packages.values():
        assert run_cppcheck(folder) == []


def test_replay_and_timing_run_clean_under_the_sanitizers(packages):
    try:
        out = sanitized_replay(packages["do"], steps=5_000)
    except Exception as exc:  # no compiler that links the sanitizers here
        if type(exc).__name__ == "MissingDependencyError":
            pytest.skip(str(exc))
        raise
    assert "refused 0" in out["replay"] and "first_above -1" in out["replay"]
    assert "steps 5000" in out["timing"]


@pytest.mark.skipif(not has_libfuzzer(), reason="clang with libFuzzer is not installed")
@pytest.mark.parametrize("target", ["recording", "step"])
def test_a_short_fuzz_run_finds_nothing(packages, target):
    report = fuzz(packages["sta"], target, 5_000, seed=3)
    assert report.crashes == 0, report.report
    assert report.inputs == 5_000 and report.edges > 50


@pytest.mark.skipif(not has_libfuzzer(), reason="clang with libFuzzer is not installed")
def test_the_fuzzer_finds_a_planted_bug(packages, tmp_path):
    """A refusal that writes the state (here the last accepted time) is caught by the step target's checks."""
    broken = tmp_path / "broken"
    shutil.copytree(packages["sta"], broken)
    source = broken / "controller.c"
    text = source.read_text()
    refusal = "  safe_torque(s, tau_out);\n  if (++s->missed"
    assert refusal in text
    source.write_text(text.replace(refusal, "  s->t_last = t;\n" + refusal))
    report = fuzz(broken, "step", 50_000, seed=3)
    assert report.crashes == 1 and "check failed" in report.report


def test_the_example_loop_runs_at_the_sample_time_and_counts_its_overruns(packages):
    """``loop.c``: clock_nanosleep at absolute times; 0.5 s of wall time is 5 000 samples at 10 kHz."""
    folder = packages["sta"]
    report = run_loop(folder, 0.5)
    assert report.samples == 5_000 and report.period_us == pytest.approx(100.0)
    assert report.refused == 0  # the recording over and over, each pass from ctrl_init
    assert 0 <= report.behind <= report.overruns <= report.samples
    readme = (folder / "README.md").read_text()
    assert "clock_nanosleep" in readme and "Jitter and missed deadlines" in readme
    assert "not clipped" in readme and "simulated_drive" in readme
