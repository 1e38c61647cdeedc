"""The state-of-the-art velocity estimators: second methods, exactness and the accuracy theorems.

Each estimator is checked against an independent reference (the existing Levant schemes,
``np.roots``, the characteristic polynomial, the ORE's worst-case bound), for exactness without
noise on a polynomial of its degree, and for the scaling of its error with the noise bound ε and
the sample time h that its theory states (fitted log-log slopes; no timing).
"""

from math import comb

import numpy as np
import pytest

import sensorless_ctrl as sc
from sensorless_ctrl.backend import NumpyBackend
from sensorless_ctrl.errors import InvalidParameterError
from sensorless_ctrl.observers.filtering import chain_gains, solve_implicit_chain
from sensorless_ctrl.observers.homogeneous import eigenvalue_gain_coefficients, taylor_matrix
from sensorless_ctrl.observers.levant import NONRECURSIVE_GAINS
from sensorless_ctrl.robot import load_robot

H = 1e-4


@pytest.fixture(scope="module")
def robot():
    """Used for its 5 joints: five channels per run."""
    return load_robot("catalyst5")


def run(observer, y):
    ops = observer.ops
    state, _, v = observer.start(ops, observer.measurement(y[0]))
    out = [v]
    for k in range(1, len(y)):
        state, _, v = observer.update(ops, state, observer.measurement(y[k]))
        out.append(v)
    return np.array(out)


def run_traced(observer, y):
    """:func:`run` through the law traced on CasADi (one ``mapaccum`` over the samples).

    The same law: ``test_laws.test_traced_observer_matches_the_numeric_update`` holds each traced
    step to the numeric one. Used for the filtering differentiators, whose implicit steps CasADi's
    virtual machine evaluates about 40 times faster than numpy (measured 0.15 s against 5.5 s for
    10⁴ samples of the order-2 filter). The ORE stays on :func:`run`: its traced graph is slower
    to evaluate than its numeric step (12 s against 3.6 s).
    """
    if not isinstance(observer, sc.FilteringDifferentiator):
        return run(observer, y)
    from sensorless_ctrl.symbolic.trace import trace_observer

    law = trace_observer(observer)
    state, _, v0 = law.start(y[0])
    _, _, v = law.step.mapaccum(len(y) - 1)(state, np.asarray(y[1:]).T)
    return np.vstack([np.asarray(v0).T, np.asarray(v).T])


def signal(t):
    """f and ḟ; |f̈| ≤ 5.5, |f'''| ≤ 14.5."""
    return np.sin(t) + 0.5 * np.sin(3 * t), np.cos(t) + 1.5 * np.cos(3 * t)


#: name → (factory(robot, h, L), differentiation order n). L bounds |f^(n+1)|.
ESTIMATORS = {
    "filtering nf=1": (lambda r, h, L: sc.FilteringDifferentiator(r, h, filter_order=1, L=L), 1),
    "filtering nf=2": (lambda r, h, L: sc.FilteringDifferentiator(r, h, filter_order=2, L=L), 1),
    "filtering nf=1 explicit": (
        lambda r, h, L: sc.FilteringDifferentiator(r, h, filter_order=1, L=L, scheme="explicit"),
        1,
    ),
    "filtering n=2": (lambda r, h, L: sc.FilteringDifferentiator(r, h, filter_order=1, L=L, order=2), 2),
    "ore": (lambda r, h, L: sc.OptimalRobustExactDifferentiator(r, h, L=L, noise_bound=1e-3), 1),
    "ore raw": (
        lambda r, h, L: sc.OptimalRobustExactDifferentiator(r, h, L=L, noise_bound=1e-3, output_filter=False),
        1,
    ),
    "homogeneous": (lambda r, h, L: sc.DiscreteHomogeneousDifferentiator(r, h, L=L), 1),
    "homogeneous nf=1": (lambda r, h, L: sc.DiscreteHomogeneousDifferentiator(r, h, filter_order=1, L=L), 1),
    "homogeneous n=2": (lambda r, h, L: sc.DiscreteHomogeneousDifferentiator(r, h, order=2, L=L), 2),
}
EXACT = [name for name in ESTIMATORS if "explicit" not in name]  # explicit Euler chatters by h λ0 L


# --------------------------------------------------------------------------- second methods
@pytest.mark.parametrize("scheme", ["implicit", "explicit"])
def test_filtering_of_order_zero_is_the_levant_differentiator(robot, scheme):
    """One step from 2000 random states and samples, both inside and outside the sliding set.

    (Whole trajectories part at round-off: the sign term turns a 1e-16 difference at a switching
    instant into a jump of h λ0 L.)
    """
    a = sc.FilteringDifferentiator(robot, H, filter_order=0, L=11.0, scheme=scheme)
    b = sc.LevantDifferentiator(robot, H, lambda0=1.1, lambda1=1.5, L=11.0, scheme=scheme)
    rng = np.random.default_rng(3)
    inside = 0
    for _ in range(2000):
        z0, z1 = rng.uniform(-2, 2, 5), rng.uniform(-3, 3, 5)
        f = z0 + H * z1 + rng.choice([1e-9, 1e-7, 1e-3], 5) * rng.standard_normal(5)
        inside += int(np.sum(np.abs(z0 + H * z1 - f) <= H * H * 1.1 * 11.0))
        for x, y in zip(
            a.update(a.ops, (z0, z1), a.measurement(f)), b.update(b.ops, (z0, z1), b.measurement(f)), strict=True
        ):
            np.testing.assert_allclose(
                np.concatenate(x) if isinstance(x, tuple) else x,
                np.concatenate(y) if isinstance(y, tuple) else y,
                rtol=1e-12,
                atol=1e-10,  # inside, z1⁺ = z1 − b / h: the round-off of b (≈ 4e-16) over h
            )
    assert 1000 < inside < 9000  # both cases are exercised


def test_implicit_step_root_matches_numpy_roots(robot):
    ops = NumpyBackend(robot)
    rng = np.random.default_rng(11)
    worst = 0.0
    for m in range(2, 6):
        for _ in range(300):
            h, L = 10 ** rng.uniform(-5, -2), 10 ** rng.uniform(-1, 4)
            k, _ = chain_gains(NONRECURSIVE_GAINS[m], np.full(1, L))
            c = [h ** (j + 1) * kj for j, kj in enumerate(k)]
            beta = np.array([rng.choice([-1.0, 1.0]) * c[m][0] * 10 ** rng.uniform(-1, 6)])
            s, zeta = solve_implicit_chain(ops, beta, c, np.ones(1))
            rest = abs(beta[0]) - c[m][0]
            if rest <= 0:
                assert s[0] == 0.0 and zeta[0] == pytest.approx(beta[0] / c[m][0])
                continue
            assert zeta[0] == np.sign(beta[0])
            poly = np.concatenate([[1.0], [cj[0] for cj in c[:m]], [-rest]])
            roots = np.roots(poly)
            ref = roots[(np.abs(roots.imag) <= 1e-9 * np.abs(roots)) & (roots.real > 0)].real.max()
            worst = max(worst, abs(s[0] - ref) / ref)
    assert worst < 1e-12


@pytest.mark.parametrize("size", [2, 3, 4, 5])
def test_homogeneous_gain_places_every_eigenvalue_at_zeta(size):
    h = 1e-3
    phi = taylor_matrix(size, h)
    np.testing.assert_allclose(phi, _expm_chain(size, h), rtol=1e-14, atol=1e-300)
    coefficients = eigenvalue_gain_coefficients(size, h)
    c = np.eye(size)[0]
    assert np.abs(coefficients[:, 0]).max() == 0.0  # no gain at ζ = 1, exactly
    for zeta in (0.0, 0.3, 0.9, 0.999):
        gain = sum(coefficients[:, d] * (1.0 - zeta) ** d for d in range(size + 1))
        closed = (np.eye(size) - np.outer(gain, c)) @ phi
        expected = [comb(size, k) * (-zeta) ** k for k in range(size + 1)]  # (x − ζ)^size
        np.testing.assert_allclose(np.poly(closed), expected, atol=1e-9)


def _expm_chain(size, h):
    """exp(A h) by its power series for the nilpotent shift matrix A (a second method)."""
    a = np.diag(np.ones(size - 1), 1) * h
    out, term = np.eye(size), np.eye(size)
    for k in range(1, size):
        term = term @ a / k
        out = out + term
    return out


# ---------------------------------------------------------------------------------- exactness
@pytest.mark.parametrize("name", EXACT)
def test_exact_without_noise_on_a_polynomial_of_its_degree(robot, name):
    """A ramp for n = 1; a parabola for the Taylor-matrix differentiator of order 2.

    The implicit Euler chain of the filtering differentiator of order 2 turns z1 into the
    backward difference of z0 (see its docstring): exact on ramps, not on parabolas.
    """
    make, n = ESTIMATORS[name]
    t = np.arange(0, 1.0, H)
    degree = 2 if name == "homogeneous n=2" else 1
    coef = np.array([0.3, 0.7, -1.1])[: degree + 1]
    f = sum(c * t**i for i, c in enumerate(coef))
    df = sum(i * c * t ** (i - 1) for i, c in enumerate(coef) if i)
    v = run(make(robot, H, 20.0 if n == 1 else 60.0), np.tile(f[:, None], 5))
    late = t > 0.5
    assert np.abs(v[late] - df[late, None]).max() < 1e-7  # round-off: 1e-16 / h ≈ 1e-12 per sample


def test_homogeneous_position_estimate_is_exact_on_a_ramp_with_filtering(robot):
    """The first-order hold in the filtering integrators: z0 does not lag half a sample."""
    t = np.arange(0, 1.0, H)
    f = 0.3 + 0.7 * t
    obs = sc.DiscreteHomogeneousDifferentiator(robot, H, filter_order=2, L=20.0)
    ops = obs.ops
    state, _, _ = obs.start(ops, obs.measurement(np.full(5, f[0])))
    for k in range(1, t.size):
        state, q_hat, _ = obs.update(ops, state, obs.measurement(np.full(5, f[k])))
    assert np.abs(q_hat - f[-1]).max() < 1e-10


# ------------------------------------------------------------------------------- asymptotics
@pytest.mark.parametrize("name", list(ESTIMATORS))
def test_error_scales_with_the_noise_as_the_theorem_states(robot, name):
    """Worst-case accuracy ~ ε^(n/(n+1)): slope 1/2 for first order, 2/3 for second order.

    The fitted slope of the peak error (over 5 channels, after convergence) against
    ε = 1e-5, 1e-4, 1e-3 at h = 2e-4 s, where the sampling term ~L h is 5 times smaller than
    the smallest noise term. Random noise does not attain the worst case at every level, so the
    band is wide; a linear differentiator (or a noise-blind one) would give 1 (or 0).
    """
    make, n = ESTIMATORS[name]
    h = 2e-4
    t = np.arange(0, 2.0, h)
    f, df = signal(t)
    rng = np.random.default_rng(7)
    eps = np.array([1e-5, 1e-4, 1e-3])
    errs = []
    late = t > 1.2
    for e in eps:
        v = run_traced(make(robot, h, 11.0 if n == 1 else 45.0), f[:, None] + rng.uniform(-e, e, (t.size, 5)))
        errs.append(np.abs(v[late] - df[late, None]).max())
    slope = np.polyfit(np.log(eps), np.log(errs), 1)[0]
    assert errs[0] < errs[1] < errs[2]
    expected = n / (n + 1)
    assert expected - 0.2 < slope < expected + 0.2, slope


@pytest.mark.parametrize("name", list(ESTIMATORS))
def test_error_scales_with_the_sample_time_as_the_theorem_states(robot, name):
    """Without noise: error ~ h for the Euler schemes and the ORE (L Δ / 2), ~ h^n for the Taylor-matrix one."""
    make, n = ESTIMATORS[name]
    steps = np.array([2e-4, 5e-4, 1e-3])
    errs = []
    for h in steps:
        t = np.arange(0, 2.0, h)
        f, df = signal(t)
        v = run_traced(make(robot, h, 11.0 if n == 1 else 45.0), np.tile(f[:, None], 5))
        errs.append(np.abs(v[t > 1.2, 0] - df[t > 1.2]).max())
    slope = np.polyfit(np.log(steps), np.log(errs), 1)[0]
    expected = 2.0 if name == "homogeneous n=2" else 1.0
    assert expected - 0.15 < slope < expected + 0.15, slope


@pytest.mark.parametrize("output_filter", [False, True])
def test_ore_stays_within_its_worst_case_bound(robot, output_filter):
    """Aldana-López et al.: |v̂ − ḟ| ≤ 2 √(2 N L) + L Δ / 2 after the memory has filled, for any noise ≤ N.

    Checked on uniform noise and on the two-level noise ±N that switches at the worst window length.
    """
    L, N, delta = 5.5, 1e-4, 1e-3
    obs = sc.OptimalRobustExactDifferentiator(robot, delta, L=L, noise_bound=N, output_filter=output_filter)
    t = np.arange(0, 10, delta)
    f, df = signal(t)
    bound = 2 * np.sqrt(2 * N * L) + L * delta / 2
    rng = np.random.default_rng(5)
    period = max(1, int(np.ceil(2 * np.sqrt(N / L) / delta)))
    square = N * np.where((np.arange(t.size) // period) % 2 == 0, 1.0, -1.0)
    for eta in (rng.uniform(-N, N, (t.size, 5)), np.tile(square[:, None], 5)):
        v = run(obs, f[:, None] + eta)
        late = t > (1.0 if output_filter else obs.memory.max() * delta)
        err = np.abs(v[late] - df[late, None]).max()
        assert err <= bound, (err, bound)
        assert err > 0.05 * bound  # the bound is not vacuous here


# ------------------------------------------------------------------------------- bad input
@pytest.mark.parametrize(
    ("make", "key"),
    [
        (lambda r: sc.FilteringDifferentiator(r, H, filter_order=True), "filter_order"),
        (lambda r: sc.FilteringDifferentiator(r, H, filter_order=5), "filter_order"),
        (lambda r: sc.FilteringDifferentiator(r, H, order=3, filter_order=3), "filter_order"),
        (lambda r: sc.FilteringDifferentiator(r, H, gains=(1.0, 2.12, 2.0)), "gains"),
        (lambda r: sc.FilteringDifferentiator(r, H, scheme="semi"), "scheme"),
        (lambda r: sc.OptimalRobustExactDifferentiator(r, H, L=0.1, noise_bound=1e-2), "noise_bound"),
        (lambda r: sc.OptimalRobustExactDifferentiator(r, H, output_filter="yes"), "output_filter"),
        (lambda r: sc.DiscreteHomogeneousDifferentiator(r, H, order=4), "order"),
        (lambda r: sc.DiscreteHomogeneousDifferentiator(r, H, r=-1.0), "r"),
    ],
)
def test_bad_parameters_are_named(robot, make, key):
    with pytest.raises(InvalidParameterError) as info:
        make(robot)
    assert info.value.name == key


# ------------------------------------------------------------------------------- the benchmark
def test_benchmark_script_runs_and_ends_with_the_ratio(tmp_path, capsys, monkeypatch):
    """``bench_differentiators.py --quick``: both tables, the CSV files and figures, and the last line."""
    import importlib.util
    import sys
    from pathlib import Path

    path = Path(__file__).parents[1] / "benchmarks" / "bench_differentiators.py"
    spec = importlib.util.spec_from_file_location("bench_differentiators", path)
    module = importlib.util.module_from_spec(spec)
    monkeypatch.setitem(sys.modules, spec.name, module)  # its dataclass looks itself up there
    spec.loader.exec_module(module)
    # the Python implementations (the compiled estimates are the next test's; compiling every
    # estimator, twice, would double this smoke test's time)
    assert module.main(["--quick", "--workers", "1", "--engine", "python", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out.strip().splitlines()
    assert out[-1].startswith("steady-state ratio best/levant: ")
    assert any(line.startswith("open loop, Ts = 0.001 s") for line in out)
    assert any(line.startswith("closed loop: sensorless super-twisting") for line in out)
    written = ("open_loop.csv", "closed_loop.csv", "closed_loop_runs.csv")
    written += ("error_vs_noise.png", "closed_loop_ranking.png")
    for name in written:
        assert (tmp_path / name).stat().st_size > 0
    assert not list(tmp_path.glob("*.tmp"))
    rows = (tmp_path / "closed_loop.csv").read_text().splitlines()
    assert len(rows) == 1 + 3 + len(module.FAMILIES)  # header, the references, one factor per family


def test_the_benchmarks_compiled_estimates_are_the_python_estimators(monkeypatch):
    """The open loop's estimates from the estimator traced and compiled as C, against its Python update."""
    import importlib.util
    import sys
    from pathlib import Path

    path = Path(__file__).parents[1] / "benchmarks" / "bench_differentiators.py"
    spec = importlib.util.spec_from_file_location("bench_differentiators", path)
    module = importlib.util.module_from_spec(spec)
    monkeypatch.setitem(sys.modules, spec.name, module)
    spec.loader.exec_module(module)
    robot = sc.load_robot("catalyst5")
    t = 0.5 + np.arange(400) * 1e-3
    y = np.sin(np.outer(t, [1.0, 2.0, 3.0, 1.5, 0.5])) + np.random.default_rng(3).uniform(-1e-4, 1e-4, (400, 5))
    for obs in (sc.LevantDifferentiator(robot, 1e-3, L=40.0), sc.FilteringDifferentiator(robot, 1e-3, L=40.0)):
        got = module._compiled_estimates(obs, y)
        state, _, first = obs.start(obs.ops, obs.measurement(y[0]))
        want = [first]
        for k in range(1, len(y)):
            state, _, v = obs.update(obs.ops, state, obs.measurement(y[k]))
            want.append(v)
        np.testing.assert_allclose(got, np.array(want), rtol=1e-9, atol=1e-9)
