"""Sweeps: sampling, local and Dask execution give the same summary, resumption after a kill."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from sensorless_ctrl.cluster import DaskPool
from sensorless_ctrl.errors import InvalidParameterError, ScenarioError
from sensorless_ctrl.metrics import compute_metrics
from sensorless_ctrl.scenario import PAPER_SCENARIO_DIR, load_scenario
from sensorless_ctrl.sweep import parse_vary, plan_sweep, run_sweep
from sensorless_ctrl.symbolic import c_compiler

STA = PAPER_SCENARIO_DIR / "gentle_circle_super_twisting.toml"
VARY = ["plant.payload.masses_kg.1=0:1", "plant.mass_factors.2=0.9:1.1"]


def short():
    return load_scenario(STA).with_overrides({"duration_s": 0.15})


def sweep(out, **kw):
    return run_sweep([short()], out, 8, [parse_vary(v) for v in VARY], seed=3, show_progress=False, **kw)


def strip(summary):
    return json.loads(json.dumps(summary))


@pytest.fixture(scope="module")
def serial_summary(tmp_path_factory):
    return sweep(tmp_path_factory.mktemp("s1"), workers=1)


def test_latin_hypercube_plan_is_seeded_and_covers_the_ranges():
    variations = [parse_vary(v) for v in VARY]
    a = plan_sweep([short()], 8, variations, seed=3)
    b = plan_sweep([short()], 8, variations, seed=3)
    c = plan_sweep([short()], 8, variations, seed=4)
    assert a == b and a != c
    values = sorted(case["values"]["plant.payload.masses_kg.1"] for case in a)
    # A Latin hypercube puts exactly one sample in each eighth of the range.
    assert [int(v * 8) for v in values] == list(range(8))
    assert all(
        case["overrides"]["plant.payload.masses_kg"][0] == case["values"]["plant.payload.masses_kg.1"] for case in a
    )
    assert len({case["overrides"]["seed"] for case in a}) == 8


def test_summary_statistics(serial_summary):
    entry = next(iter(serial_summary["scenarios"].values()))
    assert entry["runs"] == 8 and entry["failed"] == 0
    for stat in ("iae_mean", "iae_median", "iae_p95", "iae_worst"):
        assert len(entry[stat]) == 5
    assert all(lo <= hi for lo, hi in zip(entry["iae_median"], entry["iae_worst"]))
    assert all(m <= w for m, w in zip(entry["iae_mean"], entry["iae_worst"]))


def test_two_workers_give_the_same_summary(serial_summary, tmp_path):
    assert strip(sweep(tmp_path / "s2", workers=2)) == strip(serial_summary)


def test_dask_local_cluster_gives_the_same_summary(serial_summary, tmp_path):
    distributed = pytest.importorskip("distributed")
    with (
        distributed.LocalCluster(
            n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None
        ) as cluster,
        distributed.Client(cluster.scheduler_address) as client,
    ):

        def profiling() -> list[bool]:
            state = client.run(lambda dask_worker: dask_worker.periodic_callbacks["profile"].is_running())
            return sorted(state.values())

        assert profiling() == [True, True]
        with DaskPool(cluster.scheduler_address) as pool:  # the sampling profiler is paused while it runs
            assert profiling() == [False, False] and pool.submit(sum, [1, 2]).result() == 3
        assert profiling() == [True, True]  # and restarted
        summary = sweep(tmp_path / "dask", scheduler=cluster.scheduler_address)
        assert profiling() == [True, True]
    assert strip(summary) == strip(serial_summary)


def test_killed_sweep_resumes_and_runs_each_case_once(serial_summary, tmp_path):
    out = tmp_path / "killed"
    cmd = [
        sys.executable,
        "-m",
        "sensorless_ctrl.cli",
        "sweep",
        str(STA),
        "--n",
        "8",
        "--seed",
        "3",
        "--duration",
        "0.15",
        "--workers",
        "1",
        "--quiet",
        "--out",
        str(out),
    ]
    for v in VARY:
        cmd += ["--vary", v]
    proc = subprocess.Popen(cmd, start_new_session=True)
    runs = out / "runs"
    deadline = time.time() + 120
    while time.time() < deadline and len(list(runs.rglob("run_*.json"))) < 3:
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    before = {p.name: json.loads(p.read_text())["token"] for p in runs.rglob("run_*.json")}
    assert 3 <= len(before) < 8, "the sweep should be killed halfway"
    assert not (out / "summary.json").exists()
    subprocess.run(cmd, check=True)
    after = {p.name: json.loads(p.read_text())["token"] for p in runs.rglob("run_*.json")}
    assert len(after) == 8
    assert all(after[name] == token for name, token in before.items())  # finished runs were not redone
    assert strip(json.loads((out / "summary.json").read_text())) == strip(serial_summary)


def test_failed_runs_are_recorded(tmp_path):
    do = load_scenario(PAPER_SCENARIO_DIR / "gentle_circle_do_ctc.toml").with_overrides(
        {"duration_s": 0.3, "observer.name": "levant"}  # DO-CTC's Kv = 900 with the differentiator diverges
    )
    summary = run_sweep([do], tmp_path / "f", 2, [], seed=0, workers=1, show_progress=False)
    entry = next(iter(summary["scenarios"].values()))
    assert entry["failed"] == 2 and entry["diverged_share"] == 1.0
    assert "diverged" in entry["errors"]["0"]


@pytest.mark.parametrize(
    ("text", "exc", "match"),
    [
        ("plant.payload.mass=0:1", ScenarioError, "no key 'plant.payload.mass'"),
        ("nothing=0:1", ScenarioError, "no key 'nothing'"),
        ("plant.mass_factors=0.9:1.1", ScenarioError, "numbered from 1"),
        ("plant.mass_factors.0=0.9:1.1", InvalidParameterError, "number from 1"),
        (
            "plant.mass_factors[0]=0.9:1.1",
            InvalidParameterError,
            r"plant\.mass_factors\[0\] \(from 0\) is plant\.mass_factors\.1",
        ),
        ("plant.mass_factors.2.x=0.9:1.1", ScenarioError, "no key 'plant.mass_factors.2.x'"),
        ("duration_s.1=0:1", ScenarioError, "'duration_s' is not a list"),
        ("plant.payload.1=0:1", ScenarioError, "'plant.payload' is not a list"),
        ("plant.payload.masses_kg.8=0:1", ScenarioError, "not a list with an element 8"),
        ("duration_s=2:1", InvalidParameterError, "non-empty range"),
        ("duration_s=1:1", InvalidParameterError, "non-empty range"),
        ("duration_s", InvalidParameterError, "KEY=LOW:HIGH"),
        ("duration_s=a:b", InvalidParameterError, "numbers"),
    ],
)
def test_bad_variations(text, exc, match):
    with pytest.raises(exc, match=match):
        plan_sweep([short()], 2, [parse_vary(text)], seed=0)


def test_a_list_element_is_numbered_from_1_and_the_override_is_the_list_with_it_changed():
    base = short()
    (plan,) = plan_sweep([base], 1, [parse_vary("plant.mass_factors.2=1.5:1.6")], seed=0)
    factors = plan["overrides"]["plant.mass_factors"]
    assert factors[0] == base.data["plant"]["mass_factors"][0] and 1.5 <= factors[1] <= 1.6
    assert factors[2:] == base.data["plant"]["mass_factors"][2:]
    # keys through an array of tables: two of them change one list, each keeps the other's value
    disturbances = base.data["plant"]["disturbance"]
    vary = [parse_vary("plant.disturbance.2.frequency_hz=1:3"), parse_vary("plant.disturbance.1.amplitude_nm.2=0:0.1")]
    (plan,) = plan_sweep([base], 1, vary, seed=0)
    new = plan["overrides"]["plant.disturbance"]
    assert 1 <= new[1]["frequency_hz"] <= 3 and 0 <= new[0]["amplitude_nm"][1] <= 0.1
    assert new[0]["amplitude_nm"][::2] == disturbances[0]["amplitude_nm"][::2] and new[2:] == disturbances[2:]
    assert new[1]["frequency_hz"] == plan["values"]["plant.disturbance.2.frequency_hz"]
    assert base.data["plant"]["disturbance"] == disturbances  # the scenario itself is unchanged


def test_out_folder_of_another_sweep_is_refused(serial_summary, tmp_path):
    sweep(tmp_path / "x", workers=1)
    with pytest.raises(InvalidParameterError, match="holding this very sweep"):
        run_sweep([short()], tmp_path / "x", 4, [], seed=3, show_progress=False)


@pytest.mark.skipif(c_compiler() is None, reason="the compiled engine needs a C compiler")
def test_compiled_sweep_records_do_not_depend_on_workers_or_lanes(tmp_path):
    """Each run's metrics equal those of the case run alone (same seed), for 1 or 2 workers and 1, 4 or 8 lanes."""
    scenario = load_scenario(STA).with_overrides({"duration_s": 0.1, "engine": "compiled"})
    variations = [parse_vary(v) for v in VARY]

    def records(out):
        return {p.name: json.loads(p.read_text())["metrics"] for p in sorted((out / "runs").rglob("run_*.json"))}

    seen = []
    for workers, lanes in ((1, 1), (2, 4), (1, 8)):
        out = tmp_path / f"w{workers}l{lanes}"
        run_sweep([scenario], out, 6, variations, seed=3, workers=workers, show_progress=False, lanes=lanes)
        seen.append(records(out))
    assert seen[0] == seen[1] == seen[2]
    plan = plan_sweep([scenario], 6, variations, seed=3)
    for case in plan:
        alone = scenario.with_overrides(case["overrides"])
        result = alone.run()
        m = alone.data["metrics"]
        metrics = compute_metrics(result, m["band_rad"], m["t_settle_s"], robot=alone.robot())
        expected = json.loads(json.dumps(metrics.to_dict()))
        got = seen[0][f"run_{case['index']:05d}.json"]
        # the sweep's metrics are accumulated inside the rollout: the joint metrics are the same
        # bits, the tool's (another forward kinematics, another summation order) within 1e-12
        assert got.keys() == expected.keys()
        for key, value in expected.items():
            if key.startswith("tool_"):
                assert got[key] == pytest.approx(value, rel=1e-12), key
            else:
                assert got[key] == value, key


@pytest.mark.skipif(c_compiler() is None, reason="the compiled engine needs a C compiler")
def test_a_batch_keeps_each_run_apart(tmp_path):
    """Runs of different durations and a diverging run in one batch: each lane equals its run alone."""
    from sensorless_ctrl.engine.compiled import CompiledRun, simulate_compiled, simulate_compiled_batch
    from sensorless_ctrl.errors import SimulationDivergedError

    b = load_scenario(PAPER_SCENARIO_DIR / "gentle_circle_do_ctc.toml").build()
    runs = [
        CompiledRun(b.plant, b.observer, b.controller, b.reference, 0.05, b.q0, None, 1),
        CompiledRun(b.plant, b.observer, b.controller, b.reference, 0.02, b.q0, None, 2),
        CompiledRun(b.plant, b.observer, b.controller, b.reference, 0.05, b.q0, np.full(5, 2e3), 3),  # diverges
    ]
    outs = simulate_compiled_batch(runs, chunk=150, lanes=4)
    assert isinstance(outs[2], SimulationDivergedError) and outs[2].time_s == 0.0
    for run, out in zip(runs[:2], outs[:2]):
        alone = simulate_compiled(
            run.plant, run.observer, run.controller, run.reference, run.duration_s, q0=run.q0, seed=run.seed
        )
        np.testing.assert_array_equal(out.q, alone.q)
        np.testing.assert_array_equal(out.tau, alone.tau)
    assert len(outs[1].t_s) == 201 and len(outs[0].t_s) == 501


def test_histories_on_request(tmp_path):
    """Records hold metrics only; --histories N stores each run's histories every N samples beside it."""
    from sensorless_ctrl.simulate import SimulationResult

    scenario = load_scenario(STA).with_overrides({"duration_s": 0.1})
    run_sweep([scenario], tmp_path / "plain", 2, [], seed=1, workers=1, show_progress=False)
    assert not list((tmp_path / "plain").rglob("*.npz"))
    run_sweep([scenario], tmp_path / "kept", 2, [], seed=1, workers=1, show_progress=False, histories_every=10)
    files = sorted((tmp_path / "kept").rglob("run_*.npz"))
    assert len(files) == 2
    for f in files:
        data = SimulationResult.load(f)
        record = json.loads(f.with_suffix(".json").read_text())
        assert data.meta["decimated_every"] == 10 and len(data.t_s) == 101
        np.testing.assert_allclose(record["metrics"]["iae"], np.trapezoid(np.abs(data.e), data.t_s, axis=0), rtol=0.05)
    with pytest.raises(InvalidParameterError, match="histories"):
        run_sweep([scenario], tmp_path / "bad", 2, [], workers=1, show_progress=False, histories_every=-1)


@pytest.mark.skipif(c_compiler() is None, reason="the compiled engine needs a C compiler")
def test_a_sweep_over_a_drive_parameter_has_the_chattering_in_runs_csv_and_the_summary(tmp_path):
    """The torque loop's time constant varied: one library (an input), the chattering of each run as run alone."""
    import csv

    scenario = load_scenario(STA).with_overrides(
        {
            "duration_s": 0.3,
            "engine": "compiled",
            "metrics.t_settle_s": 0.1,
            "plant.actuator.enabled": True,
            "plant.actuator.delay_samples": 1,
        }
    )
    variations = [parse_vary("plant.actuator.time_constant_s=2e-4:3e-3")]
    out = tmp_path / "sw"
    summary = run_sweep([scenario], out, 4, variations, seed=3, workers=1, show_progress=False)
    rows = list(csv.DictReader((out / "runs.csv").open()))
    assert {f"chatter_{m}_j{j}" for m in ("e_rad", "tau_nm", "hz") for j in (1, 5)} <= set(rows[0])
    entry = next(iter(summary["scenarios"].values()))
    assert {"chatter_e_rad", "chatter_power_rad2_s2", "chatter_tv_tau_per_s"} <= set(entry["metrics"])
    for case in plan_sweep([scenario], 4, variations, seed=3):
        alone = scenario.with_overrides(case["overrides"])
        m = alone.metrics_of(alone.run())
        row = rows[case["index"]]
        got = [float(row[f"chatter_e_rad_j{j + 1}"]) for j in range(5)]
        np.testing.assert_allclose(got, m.chatter_e_rad, rtol=1e-8)  # runs.csv keeps 9 digits
    values = sorted(float(r["chatter_e_rad_j1"]) for r in rows)
    assert values[-1] > values[0]  # the time constants made a difference
    # summary.csv names the scenario as runs.csv does, and its mean is the mean of runs.csv's column
    stats = list(csv.DictReader((out / "summary.csv").open()))
    assert {(r["scenario"], r["name"]) for r in stats} == {(r["scenario"], r["name"]) for r in rows}
    mean = next(r for r in stats if r["statistic"] == "chatter_e_rad_mean" and r["joint"] == "j1")
    assert float(mean["value"]) == pytest.approx(np.mean([float(r["chatter_e_rad_j1"]) for r in rows]), rel=1e-8)


def test_varying_a_key_of_a_section_left_off_is_refused():
    with pytest.raises(InvalidParameterError, match=r"\[plant.flexibility\] has enabled = false") as exc:
        plan_sweep([short()], 2, [parse_vary("plant.flexibility.stiffness_nm_rad=1e3:1e4")], seed=1)
    assert exc.value.name == "--vary"
    with pytest.raises(InvalidParameterError, match=r"\[plant.actuator\]"):
        plan_sweep([short()], 2, [parse_vary("plant.actuator.time_constant_s=1e-4:1e-3")], seed=1)
    on = short().with_overrides({"plant.actuator.enabled": True})
    assert len(plan_sweep([on], 2, [parse_vary("plant.actuator.time_constant_s=1e-4:1e-3")], seed=1)) == 2


def test_a_sweep_of_short_runs_notes_their_short_window_once_without_raw_warnings(tmp_path):
    """Sweeps printed a raw ShortWindowWarning, source line and all, from every worker; now one note per scenario."""
    out = subprocess.run(
        [sys.executable, "-m", "sensorless_ctrl.cli", "sweep", str(STA), "--vary", "plant.payload.masses_kg.1=0:1",
         "--n", "2", "--duration", "0.05", "--workers", "2", "--out", str(tmp_path / "s"), "--quiet"],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    assert "ShortWindowWarning" not in out.stderr and "warnings.warn" not in out.stderr
    notes = [line for line in out.stderr.splitlines() if line.startswith("note:")]
    assert len(notes) == 1 and "2 of 2 runs have a window after t_settle shorter than 0.5 s" in notes[0]


@pytest.mark.parametrize(("greeting", "says"), [(None, "did not greet"), (b"HTTP/1.1 400 Bad Request\r\n", "protocol")])
def test_a_scheduler_address_that_is_not_a_dask_scheduler_is_refused_in_bounded_time(greeting, says):
    """A port that accepts and never answers hung the sweep past 120 s; one that speaks HTTP allocated 3 EiB."""
    import socket
    import threading

    from sensorless_ctrl.sweep import check_scheduler

    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    server.listen(1)
    port = server.getsockname()[1]
    done = threading.Event()

    def serve():
        conn, _ = server.accept()
        if greeting is not None:
            conn.sendall(greeting)
        done.wait(5.0)
        conn.close()

    thread = threading.Thread(target=serve, daemon=True)
    thread.start()
    start = time.monotonic()
    try:
        with pytest.raises(InvalidParameterError, match=says) as exc:
            check_scheduler(f"tcp://127.0.0.1:{port}", timeout_s=0.5)
    finally:
        done.set()
        thread.join(2.0)
        server.close()
    assert time.monotonic() - start < 3.0 and exc.value.name == "scheduler"


def _imported(name):
    import sys

    return name in sys.modules


def test_a_pools_preloaded_modules_are_imported_before_its_workers_fork():
    """Forked workers share what the parent imported before the fork (``preload``), instead of importing it each."""
    import subprocess
    import sys

    code = (
        "import sys\n"
        "from sensorless_ctrl._workers import WorkerPool\n"
        "from tests.test_sweep import _imported\n"
        "name = 'xml.dom.minidom'\n"
        "assert name not in sys.modules\n"
        "with WorkerPool(1, preload=(name,)) as pool:\n"
        "    assert name in sys.modules\n"
        "    print(pool.submit(_imported, name).result())\n"
        "with WorkerPool(1) as pool:\n"
        "    print(pool.submit(_imported, 'xml.sax.handler').result())\n"
    )
    root = Path(__file__).resolve().parents[1]  # where ``tests`` imports from
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=root)
    assert done.returncode == 0, done.stderr
    assert done.stdout.split() == ["True", "False"]  # preloaded: in the worker before its task; else not
