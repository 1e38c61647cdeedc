"""Observers and controllers traced into CasADi functions, from the code the Python engine runs.

:func:`trace_observer` and :func:`trace_controller` call a law's own methods with the CasADi
backend and symbolic arguments, so the functions they return are the law itself, not a copy:

* observer: ``NAME_start(y[, y_v][, q, v]) → (state, q_hat, v_hat)`` and
  ``NAME_step(state, y[, y_v][, q, v]) → (state_next, q_hat, v_hat)``, whose inputs are what
  the observer reads (``y_v`` for ``"velocity_sensor"``, the true ``q, v`` for ``"truth"``);
* controller: ``NAME_start(q_hat, v_hat) → state`` and
  ``NAME_step(state, t, q_hat, v_hat, qd, dqd, ddqd) → (state_next, tau)``.

States are flattened into one vector (:func:`sensorless_ctrl.backend.flatten_state`); a law
whose code calls numpy or Pinocchio directly raises
:class:`~sensorless_ctrl.errors.NotCompilableError`, which says where and why.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from sensorless_ctrl.backend import Measurement, flatten_state, state_sizes, unflatten_state
from sensorless_ctrl.controllers.base import Controller
from sensorless_ctrl.errors import NotCompilableError, SensorlessCtrlError
from sensorless_ctrl.observers.base import Observer
from sensorless_ctrl.symbolic.backend import CasadiBackend

__all__ = ["TracedLaw", "law_name", "trace", "trace_controller", "trace_observer"]


@dataclass(frozen=True, eq=False)
class TracedLaw:
    """A law as two CasADi functions.

    Attributes:
        part: The observer or controller it was traced from.
        start: The first sample (observer) or the initial state (controller).
        step: Every later sample.
        state_structure: The structure of the state (see :func:`~sensorless_ctrl.backend.state_sizes`).
        n_state: Size of the flattened state.
    """

    part: Any
    start: ca.Function
    step: ca.Function
    state_structure: Any
    n_state: int


def law_name(part: Observer | Controller) -> str:
    """The name the traced functions carry: the registered name, else the class name."""
    return part.registered_name or type(part).__name__


def _trace(part: Any, method: str, fn: Callable[[], Any]) -> Any:
    try:
        return fn()
    except SensorlessCtrlError:
        raise
    except Exception as exc:  # what numpy or Pinocchio raise when handed CasADi symbols
        raise NotCompilableError(
            part,
            f"{type(part).__name__}.{method} does not run on CasADi symbols ({type(exc).__name__}: {exc})",
        ) from exc


def _column(part: Any, method: str, value: Any, n: int) -> ca.SX:
    try:
        out = value if isinstance(value, ca.SX) else ca.SX(ca.DM(value))
    except Exception as exc:
        raise NotCompilableError(
            part, f"{type(part).__name__}.{method} returned a {type(value).__name__}, not a vector of CasADi symbols"
        ) from exc
    if out.numel() != n:
        raise NotCompilableError(
            part, f"{type(part).__name__}.{method} returned {out.numel()} values where {n} are due"
        )
    return ca.reshape(out, n, 1)


def _flat(ops: CasadiBackend, part: Any, method: str, state: Any) -> ca.SX:
    flat = _trace(part, method, lambda: flatten_state(ops, state))
    return _column(part, method, flat, flat.numel() if isinstance(flat, ca.SX) else int(np.size(flat)))


def trace_observer(observer: Observer) -> TracedLaw:
    """The observer's ``start`` and ``update`` traced on the CasADi backend."""
    robot = observer.robot
    nq, nv = robot.nq, robot.nv
    ops = CasadiBackend(robot)
    y, yv, q, v = ca.SX.sym("y", nq), ca.SX.sym("y_v", nv), ca.SX.sym("q", nq), ca.SX.sym("v", nv)
    ins, names = [y], ["y"]
    if "velocity_sensor" in observer.reads:
        ins, names = [*ins, yv], [*names, "y_v"]
    if "truth" in observer.reads:
        ins, names = [*ins, q, v], [*names, "q", "v"]
    meas = Measurement(observer.reads, y, yv, q, v)
    s0, qh0, vh0 = _trace(observer, "start", lambda: observer.start(ops, meas))
    flat0 = _flat(ops, observer, "start", s0)
    structure, n = state_sizes(s0), int(flat0.numel())
    state = ca.SX.sym("state", n)
    s1, qh1, vh1 = _trace(observer, "update", lambda: observer.update(ops, unflatten_state(state, structure), meas))
    name = law_name(observer)
    start = ca.Function(
        f"{name}_start",
        ins,
        [flat0, _column(observer, "start", qh0, nq), _column(observer, "start", vh0, nv)],
        names,
        ["state", "q_hat", "v_hat"],
    )
    flat1 = _column(observer, "update", _flat(ops, observer, "update", s1), n)
    step = ca.Function(
        f"{name}_step",
        [state, *ins],
        [flat1, _column(observer, "update", qh1, nq), _column(observer, "update", vh1, nv)],
        ["state", *names],
        ["state_next", "q_hat", "v_hat"],
    )
    return TracedLaw(observer, start, step, structure, n)


def trace_controller(controller: Controller) -> TracedLaw:
    """The controller's ``initial_state`` and ``update`` traced on the CasADi backend."""
    robot = controller.model
    nq, nv = robot.nq, robot.nv
    ops = CasadiBackend(robot)
    t = ca.SX.sym("t")
    q_hat, v_hat = ca.SX.sym("q_hat", nq), ca.SX.sym("v_hat", nv)
    qd, dqd, ddqd = ca.SX.sym("qd", nq), ca.SX.sym("dqd", nv), ca.SX.sym("ddqd", nv)
    s0 = _trace(controller, "initial_state", lambda: controller.initial_state(ops, q_hat, v_hat))
    flat0 = _flat(ops, controller, "initial_state", s0)
    structure, n = state_sizes(s0), int(flat0.numel())
    state = ca.SX.sym("state", n)
    s1, tau = _trace(
        controller,
        "update",
        lambda: controller.update(ops, unflatten_state(state, structure), t, q_hat, v_hat, qd, dqd, ddqd),
    )
    name = law_name(controller)
    start = ca.Function(f"{name}_start", [q_hat, v_hat], [flat0], ["q_hat", "v_hat"], ["state"])
    step = ca.Function(
        f"{name}_step",
        [state, t, q_hat, v_hat, qd, dqd, ddqd],
        [
            _column(controller, "update", _flat(ops, controller, "update", s1), n),
            _column(controller, "update", tau, nv),
        ],
        ["state", "t", "q_hat", "v_hat", "qd", "dqd", "ddqd"],
        ["state_next", "tau"],
    )
    return TracedLaw(controller, start, step, structure, n)


def trace(part: Observer | Controller) -> TracedLaw:
    """:func:`trace_observer` or :func:`trace_controller`, whichever ``part`` is."""
    if isinstance(part, Observer):
        return trace_observer(part)
    if isinstance(part, Controller):
        return trace_controller(part)
    raise NotCompilableError(part, "it is neither an Observer nor a Controller")
