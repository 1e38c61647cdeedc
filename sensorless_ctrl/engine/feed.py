"""The inputs of a streamed rollout, fed block by block: what the C loop does not make itself.

``rollout_stream`` (:mod:`sensorless_ctrl.native.batched_c`) makes each sample's input row in C,
value for value what :func:`~sensorless_ctrl.engine.compiled.sample_inputs` writes from the
whole-run arrays of :func:`~sensorless_ctrl.simulate.prepare_run`:

- the noise is drawn in C from the run's own numpy generators (their bit generators, in numpy's
  order), so no noise array exists;
- the payload is held in C from its switches;
- τd is summed in C from the shapes of the disturbance's terms (a shape is shared by every run
  whose term differs only in its amplitudes, as a study's conditions do) or read from its grid;
- the reference rows are read from arrays: for a run of at most :data:`WHOLE_SAMPLES` samples,
  the whole-run samples that every run of that reference shares; for a longer one, a block of
  rows at a time, so that the memory of a run does not grow with its duration.

Runs whose inputs C does not make (a noise or disturbance class of one's own, more payload
switches than :data:`~sensorless_ctrl.native.batched_c.MAX_SWITCHES`) are fed from the whole-run
arrays instead (:func:`supported`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Any

import numpy as np

from sensorless_ctrl.native.batched_c import (
    MAX_SWITCHES,
    MAX_TERMS,
    NOISE_KINDS,
    STREAM_I,
    STREAM_P,
    stream_f_rows,
)
from sensorless_ctrl.plant import Disturbance, DisturbanceTerm, MeasurementNoise, Plant
from sensorless_ctrl.references.base import JointReference
from sensorless_ctrl.simulate import RunPlan, disturbance_grid, noise_generators, reference_samples

__all__ = ["WHOLE_SAMPLES", "LaneFeed", "supported"]

#: Runs of at most this many samples read the whole-run reference samples (shared by the runs of
#: one reference); longer runs are fed a block of rows at a time.
WHOLE_SAMPLES = 250_001

#: Shapes of disturbance terms on a half-step grid, shared by the runs that differ in amplitudes.
_SHAPES: dict[Any, np.ndarray] = {}


def _noise_kind(noise: MeasurementNoise) -> tuple[int, float, float] | None:
    """(kind, lo, range) of a noise C draws as numpy does, or None for a noise class of one's own."""
    if type(noise).sample is not MeasurementNoise.sample:
        return None
    if noise.amplitude == 0:
        return NOISE_KINDS["none"], 0.0, 0.0
    a = float(noise.amplitude)
    if noise.kind == "uniform":  # numpy: lower + (high - lower) * next_double
        return NOISE_KINDS["uniform"], -a, a - (-a)
    return NOISE_KINDS["gaussian"], 0.0, a  # numpy: loc + scale * standard normal


def _terms(disturbance: Disturbance) -> list[DisturbanceTerm] | None:
    """The terms C sums as ``Disturbance.evaluate`` does, or None: then τd is read from its grid."""
    if type(disturbance).evaluate is not Disturbance.evaluate or len(disturbance.terms) > MAX_TERMS:
        return None
    if any(type(term).evaluate is not DisturbanceTerm.evaluate for term in disturbance.terms):
        return None
    return list(disturbance.terms)


def supported(plant: Plant, plan: RunPlan, gaussian: bool) -> bool:
    """Whether ``rollout_stream`` makes this run's inputs (``gaussian``: the library draws Gaussian noise)."""
    kinds = [_noise_kind(plant.position_noise)]
    if plan.velocity_sensor:
        kinds.append(_noise_kind(plant.velocity_noise))
    for kind in kinds:
        if kind is None or (kind[0] == NOISE_KINDS["gaussian"] and not gaussian):
            return False
    return len(plan.switches) <= MAX_SWITCHES


def _shape_key(term: DisturbanceTerm) -> Any:
    """What a term's shape depends on: all but its joints and amplitudes (None: not to be cached)."""
    try:
        key = (type(term), dataclasses.replace(term, joints=(1,), amplitude_nm=1.0))
        hash(key)
    except (TypeError, ValueError):
        return None
    return key


def _shape(term: DisturbanceTerm, h0: int, h1: int, h_s: float, whole: bool) -> np.ndarray:
    """The term's shape on half-step rows h0..h1 (inclusive): t = row × h/2, as the grid is evaluated."""
    key = _shape_key(term)
    if whole and key is not None:
        cached = _SHAPES.get((key, h1, float(h_s)))
        if cached is not None:
            return cached
    values = np.ascontiguousarray(term.shape(np.arange(h0, h1 + 1) * (h_s / 2)), dtype=float)
    if whole and key is not None:
        values.setflags(write=False)
        if len(_SHAPES) > 32:
            _SHAPES.clear()
        _SHAPES[(key, h1, float(h_s))] = values
    return values


class LaneFeed:
    """One run's inputs for ``rollout_stream``: its rows of the pointer, integer and real arrays, block by block.

    Args:
        plant: The run's plant.
        reference: Its reference.
        plan: Its plan (:func:`~sensorless_ctrl.simulate.plan_run`).
        seed: Its seed (its noise generators are those of :func:`~sensorless_ctrl.simulate.prepare_run`).
        h_s: RK4 step [s].
        draws: Whether the lane draws noise (a padding lane, a copy of another, does not).
    """

    def __init__(
        self, plant: Plant, reference: JointReference, plan: RunPlan, seed: int, h_s: float, draws: bool = True
    ) -> None:
        nv = plant.robot.nv
        self.plant, self.reference, self.plan, self.h_s = plant, reference, plan, float(h_s)
        self.whole = plan.K + 1 <= WHOLE_SAMPLES
        self.rng_q, self.rng_v = noise_generators(seed)
        self.keep: list[Any] = []  # the arrays the pointers of the current block point into
        f_rows = {name: i for i, name in enumerate(stream_f_rows(nv))}
        i_rows = {name: i for i, name in enumerate(STREAM_I)}
        self.F = np.zeros(len(f_rows))
        self.I = np.zeros(len(i_rows), dtype=np.int64)
        self.P = np.zeros(len(STREAM_P), dtype=np.uint64)
        self._f, self._i = f_rows, i_rows
        self.F[f_rows["Ts"]] = plan.Ts_s
        self.I[i_rows["n_valid"]] = plan.K + 1
        q = _noise_kind(plant.position_noise)
        v = _noise_kind(plant.velocity_noise) if plan.velocity_sensor else (0, 0.0, 0.0)
        assert q is not None and v is not None  # supported() was asked first
        if draws:
            self.I[i_rows["q_kind"]], self.F[f_rows["q_lo"]], self.F[f_rows["q_range"]] = q
            self.I[i_rows["v_kind"]], self.F[f_rows["v_lo"]], self.F[f_rows["v_range"]] = v
        self.P[STREAM_P.index("bitgen_q")] = self.rng_q.bit_generator.ctypes.bit_generator.value or 0
        self.P[STREAM_P.index("bitgen_v")] = self.rng_v.bit_generator.ctypes.bit_generator.value or 0
        self.F[f_rows["payload0"]] = float(plant.payload.masses_kg[0])
        self.I[i_rows["n_switches"]] = len(plan.switches)
        for w, (step, mass) in enumerate(plan.switches):
            self.I[i_rows["switch_step0"] + w] = step
            self.F[f_rows["switch_mass0"] + w] = mass
        self.terms = _terms(plant.disturbance)
        if self.terms is not None:
            self.I[i_rows["n_terms"]] = len(self.terms)
            for s, term in enumerate(self.terms):
                a = f_rows["amp0_0"] + s * nv
                self.F[a : a + nv] = term.amplitudes(nv)
        self._block: tuple[int, int] | None = None

    def block(self, c0: int, c1: int) -> None:
        """Point the lane at its inputs of samples c0 to c1 (exclusive); past its end, it keeps its last block."""
        plan, h_s = self.plan, self.h_s
        n = plan.K + 1
        if c0 >= n and self._block is not None:
            return
        if self.whole:
            if self._block is not None:
                return
            lo, hi = 0, n
        else:
            lo, hi = min(c0, n - 1), min(c1, n)
        self._block = (lo, hi)
        last_h = 2 * plan.K * plan.m  # the half-step grid's last row
        h0, h1 = min(2 * plan.m * lo, last_h), min(2 * plan.m * hi, last_h)
        if self.whole:
            ref = reference_samples(self.reference, np.arange(n) * plan.Ts_s)
        else:
            ref = self.reference.sample(np.arange(lo, hi) * plan.Ts_s)
        arrays = [np.ascontiguousarray(a, dtype=float) for a in (ref.q, ref.v, ref.a)]
        shapes: list[np.ndarray] = []
        grid = None
        if self.terms is not None:
            shapes = [_shape(term, h0, h1, h_s, self.whole) for term in self.terms]
        elif self.whole:
            grid = np.ascontiguousarray(disturbance_grid(self.plant, plan.K * plan.m, h_s))
        else:
            nv = self.plant.robot.nv
            grid = np.ascontiguousarray(self.plant.disturbance.evaluate(np.arange(h0, h1 + 1) * (h_s / 2), nv))
        self.keep = [*arrays, *shapes, grid]
        for name, a in zip(("qd", "dqd", "ddqd"), arrays):
            self.P[STREAM_P.index(name)] = a.ctypes.data
        self.P[STREAM_P.index("grid")] = 0 if grid is None else grid.ctypes.data
        for s, a in enumerate(shapes):
            self.P[STREAM_P.index(f"shape{s}")] = a.ctypes.data
        self.I[self._i["ref0"]], self.I[self._i["ref_rows"]] = lo, hi - lo
        self.I[self._i["h0"]], self.I[self._i["h_rows"]] = h0, h1 - h0 + 1


def lane_arrays(feeds: Sequence[LaneFeed]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The lanes' rows side by side: P (n_P, B) as addresses, I (n_I, B), F (n_F, B), lane-minor."""
    P = np.ascontiguousarray(np.stack([f.P for f in feeds], axis=1))
    I_ = np.ascontiguousarray(np.stack([f.I for f in feeds], axis=1))
    F = np.ascontiguousarray(np.stack([f.F for f in feeds], axis=1))
    return P, I_, F
