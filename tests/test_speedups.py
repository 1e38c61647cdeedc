"""What the faster paths must keep: the same numbers and independent objects.

Each speed-up of this file replaced slower code; the tests hold the new code to a second method
(the old loop, a fresh load) or to its stated rule.
"""

from __future__ import annotations

import numpy as np
import pytest

from sensorless_ctrl.engine.compiled import LANES, preferred_lanes
from sensorless_ctrl.native import batched_c
from sensorless_ctrl.plots import envelope
from sensorless_ctrl.robot import load_robot
from sensorless_ctrl.scenario import PAPER_SCENARIO_DIR, load_scenario


def _envelope_loop(t, y, max_points):  # the loop that the vectorised envelope replaced
    n = len(t)
    if n <= max_points:
        return t, y
    bins = max_points // 2
    edges = np.linspace(0, n, bins + 1).astype(int)
    idx = []
    for a, b in zip(edges[:-1], edges[1:]):
        if b > a:
            seg = y[a:b]
            lo, hi = a + int(np.argmin(seg)), a + int(np.argmax(seg))
            idx += sorted({lo, hi})
    picked = np.asarray(idx, dtype=int)
    return t[picked], y[picked]


@pytest.mark.parametrize("n", [10, 4000, 4001, 5003, 12345, 100_001])
def test_the_envelope_keeps_each_bins_min_and_max_as_the_loop_did(n):
    rng = np.random.default_rng(n)
    t = np.arange(n) * 1e-4
    for y in (rng.normal(size=n), np.zeros(n), np.repeat(rng.normal(size=n // 7 + 1), 7)[:n]):
        a, b = envelope(t, y, 4000), _envelope_loop(t, y, 4000)
        assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])


@pytest.mark.parametrize(("isa", "lanes"), [("x86-64-v2", 2), ("x86-64-v3", 4), ("x86-64-v4", 8), ("armv8-a", 2)])
def test_batches_are_one_vector_register_wide(isa, lanes, monkeypatch):
    monkeypatch.setenv("SENSORLESS_CTRL_MARCH", isa)
    assert preferred_lanes() == lanes and lanes in LANES
    monkeypatch.delenv("SENSORLESS_CTRL_MARCH")
    assert preferred_lanes() in LANES


def test_every_lane_count_builds_at_its_measured_level():
    for lanes in LANES:
        flags = batched_c.compile_flags(lanes)
        assert batched_c.opt_level(lanes) in flags and "-ffp-contract=off" in flags
        assert sum(f.startswith("-O") for f in flags) == 1


def test_an_arm_loaded_twice_gives_independent_models():
    first = load_robot("ur5")
    first.model.inertias[1].mass = 123.0  # a caller may change its copy
    second = load_robot("ur5")
    assert second.model.inertias[1].mass != 123.0
    assert second.model.nv == first.model.nv and second.model is not first.model


def test_a_scenario_file_is_parsed_again_when_its_text_changes(tmp_path):
    text = (PAPER_SCENARIO_DIR / "gentle_circle_do_ctc.toml").read_text(encoding="utf-8")
    path = tmp_path / "s.toml"
    path.write_text(text, encoding="utf-8")
    a, b = load_scenario(path), load_scenario(path)
    assert a.spec.duration_s == b.spec.duration_s == 10.0
    path.write_text(text.replace("duration_s = 10.0", "duration_s = 3.0"), encoding="utf-8")
    assert load_scenario(path).spec.duration_s == 3.0
    assert load_scenario(str(path)).source == str(path)


def test_the_iks_pseudo_inverse_is_numpys_bit_for_bit():
    from sensorless_ctrl.references.ik import _pinv

    rng = np.random.default_rng(3)
    for n in (1, 2, 3, 5, 7):
        for trial in range(300):
            a = rng.normal(size=(3, n))
            if trial % 5 == 0:
                a[:, 0] = 0.0  # a locked joint
            if trial % 7 == 0:
                a[2] = a[1]  # rank-deficient
            assert np.array_equal(_pinv(a), np.linalg.pinv(a, rcond=1e-6))
