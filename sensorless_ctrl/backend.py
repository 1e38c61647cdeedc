"""The backend a law is written on: array and model operations, numeric or symbolic.

Every observer, controller and the plant step are written once, against a :class:`Backend`
passed to them as ``ops``. The Python engine evaluates them with :class:`NumpyBackend`
(numpy and Pinocchio); the compiled engine and the CasADi export trace the very same code
with :class:`~sensorless_ctrl.symbolic.backend.CasadiBackend` (CasADi SX and the symbolic
dynamics of :mod:`sensorless_ctrl.symbolic.dynamics`).

A law may use, besides ``ops``:

* the arithmetic operators ``+ - * / ** @`` and comparisons, elementwise on vectors,
  between arrays, scalars and constants (numpy arrays computed in ``__init__``);
* indexing and slicing of vectors;
* Python ``if`` on anything fixed when the law is configured (gains, sizes,
  ``ops.is_vector_space``), never on a value that depends on the state.

A law that calls numpy or Pinocchio directly still runs on the Python engine, but cannot be
traced: the compiled engine then says why (:class:`~sensorless_ctrl.errors.NotCompilableError`).

The state of an observer or a controller is ``None``, a vector, or a tuple of states;
:func:`flatten_state` and :func:`unflatten_state` turn it into one vector and back (the
compiled engine stores it so).

The measurement given to an observer (:class:`Measurement`) holds exactly what the observer
declares in its ``reads``: the position samples always, the noisy velocity sensor for
``"velocity_sensor"``, the plant's true state only for ``"truth"`` (oracles).
"""

from __future__ import annotations

from collections.abc import Callable
from functools import partial
from typing import Any, ClassVar

import numpy as np
import pinocchio as pin

from sensorless_ctrl.errors import UndeclaredReadError, UnknownNameError
from sensorless_ctrl.robot import Robot, add_point_mass

__all__ = [
    "READS",
    "Backend",
    "Measurement",
    "NumpyBackend",
    "flatten_state",
    "state_sizes",
    "unflatten_state",
]

#: What an observer may declare it reads.
READS = ("position", "velocity_sensor", "truth")


class Backend:
    """The operations a law may call, bound to one robot model.

    Each backend binds its own implementations of the operations below: numpy and Pinocchio
    evaluate them (:class:`NumpyBackend`), CasADi traces them
    (:class:`~sensorless_ctrl.symbolic.backend.CasadiBackend`). They are declared as callable
    attributes, not methods, because a backend binds them to functions of its library (a numpy
    ufunc, a Pinocchio algorithm with its model and data bound), which is what keeps the Python
    engine fast.

    Array operations (elementwise on vectors): ``sqrt``, ``abs``, ``sign`` (0 at 0), ``tanh``,
    ``exp``, ``floor``, ``sin``, ``cos``, ``where(condition, a, b)``, ``maximum(a, b)``,
    ``minimum(a, b)``, and :meth:`clip`; linear algebra: ``solve(A, b)`` (x with A x = b);
    construction: ``zeros(n)``, :meth:`concat`.

    Model operations of :attr:`robot` (the controller's own model for a controller):
    ``rnea(q, v, a)`` = M(q) a + C(q, v) v + g(q), :meth:`mass` (M(q), full and symmetric),
    :meth:`mass_inverse` (M(q)⁻¹), :meth:`coriolis` (the matrix C(q, v), Christoffel symbols as
    Pinocchio's ``computeCoriolisMatrix``: Ṁ − 2C is skew-symmetric), ``nle(q, v)`` =
    C(q, v) v + g(q), ``gravity(q)`` = g(q), ``aba(q, v, tau)`` (forward dynamics), and the
    configuration maps ``integrate(q, dv)`` = q ⊕ dv and ``difference(q0, q1)`` = q1 ⊖ q0.

    Kinematics of a frame (the tool's by default, or any frame of the model by name):
    :meth:`frame_position` (p [3] in the world), :meth:`frame_placement` ((p, R)),
    :meth:`frame_jacobian` (J [6 × nv], world-aligned, linear rows first: (ṗ, ω) = J v) and
    :meth:`frame_jdot_v` (J̇(q, v) v [6], so that (p̈, ω̇) = J a + J̇ v).

    Matrices: ``eye(n)``, ``dot(a, b)`` (of two vectors), ``A.T`` and ``A @ B`` as in numpy.

    Attributes:
        robot: The model the model operations use.
        symbolic: True for a tracing backend.
        is_vector_space: True when configurations add like vectors (no continuous joint).
        nq: Size of a configuration.
        nv: Size of a velocity.
    """

    name: ClassVar[str] = ""
    symbolic: ClassVar[bool] = False

    # Array operations, elementwise: x ↦ f(x).
    sqrt: Callable[..., Any]
    abs: Callable[..., Any]
    sign: Callable[..., Any]
    tanh: Callable[..., Any]
    exp: Callable[..., Any]
    floor: Callable[..., Any]
    sin: Callable[..., Any]
    cos: Callable[..., Any]
    # (condition, a, b) ↦ a where the condition holds, else b; (a, b) ↦ max, min.
    where: Callable[..., Any]
    maximum: Callable[..., Any]
    minimum: Callable[..., Any]
    # (A, b) ↦ x with A x = b; n ↦ n zeros; n ↦ the n × n identity; (a, b) ↦ a · b.
    solve: Callable[..., Any]
    zeros: Callable[..., Any]
    eye: Callable[..., Any]
    dot: Callable[..., Any]
    # Model operations (see the class docstring).
    rnea: Callable[..., Any]
    nle: Callable[..., Any]
    gravity: Callable[..., Any]
    aba: Callable[..., Any]
    integrate: Callable[..., Any]
    difference: Callable[..., Any]

    def __init__(self, robot: Robot) -> None:
        self.robot = robot
        self.is_vector_space = robot.is_vector_space
        self.nq, self.nv = robot.nq, robot.nv
        self._frame_ids: dict[str, int] = {}

    def clip(self, x: Any, lower: Any, upper: Any) -> Any:
        """X clipped to [lower, upper] elementwise."""
        return self.minimum(self.maximum(x, lower), upper)

    def concat(self, *parts: Any) -> Any:
        """The vectors one after the other."""
        raise NotImplementedError

    def mass(self, q: Any) -> Any:
        """The joint-space inertia M(q), full and symmetric [nv × nv]."""
        raise NotImplementedError

    def mass_inverse(self, q: Any) -> Any:
        """M(q)⁻¹ [nv × nv]."""
        raise NotImplementedError

    def coriolis(self, q: Any, v: Any) -> Any:
        """The Coriolis matrix C(q, v) [nv × nv], with C(q, v) v the Coriolis and centrifugal torques."""
        raise NotImplementedError

    def frame_placement(self, q: Any, frame: str | None = None) -> tuple[Any, Any]:
        """(p [3], R [3 × 3]): the frame's position and orientation in the world (default frame: the tool's)."""
        raise NotImplementedError

    def frame_position(self, q: Any, frame: str | None = None) -> Any:
        """The frame's position in the world [3] (default frame: the tool's)."""
        return self.frame_placement(q, frame)[0]

    def frame_jacobian(self, q: Any, frame: str | None = None) -> Any:
        """The frame's Jacobian [6 × nv], world-aligned (LOCAL_WORLD_ALIGNED), linear rows first."""
        raise NotImplementedError

    def frame_jdot_v(self, q: Any, v: Any, frame: str | None = None) -> Any:
        """J̇(q, v) v [6]: the frame's classical acceleration (linear first) when the joints do not accelerate."""
        raise NotImplementedError

    def frame_id(self, frame: str | None) -> int:
        """The model's index of a frame by name (None: the tool frame).

        Raises:
            UnknownNameError: The model has no frame of that name.
        """
        if frame is None:
            return self.robot.tool_frame_id
        ids = self._frame_ids
        if frame not in ids:
            model = self.robot.model
            if not isinstance(frame, str) or not model.existFrame(frame):
                raise UnknownNameError("frame", str(frame), [f.name for f in model.frames])
            ids[frame] = model.getFrameId(frame)
        return ids[frame]

    def forward_dynamics(self, payload_kg: Any) -> Any:
        """The forward dynamics (q, v, τ) → q̈ with ``payload_kg`` at the tool frame (a plant backend only)."""
        raise NotImplementedError


class NumpyBackend(Backend):
    """Numeric evaluation: numpy for arrays, Pinocchio for the model.

    Args:
        robot: The model.
        payload: Provide :meth:`forward_dynamics` with a payload (a private copy of the model
            then carries it at the tool frame, changed only when the value changes).
    """

    name = "numpy"
    sqrt = staticmethod(np.sqrt)
    abs = staticmethod(np.abs)
    sign = staticmethod(np.sign)
    tanh = staticmethod(np.tanh)
    exp = staticmethod(np.exp)
    floor = staticmethod(np.floor)
    sin = staticmethod(np.sin)
    cos = staticmethod(np.cos)
    where = staticmethod(np.where)
    maximum = staticmethod(np.maximum)
    minimum = staticmethod(np.minimum)
    solve = staticmethod(np.linalg.solve)
    zeros = staticmethod(np.zeros)
    eye = staticmethod(np.eye)
    dot = staticmethod(np.dot)

    def __init__(self, robot: Robot, payload: bool = False) -> None:
        super().__init__(robot)
        base = robot.with_payload(0.0) if payload else robot
        model = pin.Model(base.model) if payload else base.model
        data = model.createData()
        self._model, self._data = model, data
        self._lower = np.tril_indices(model.nv, -1)
        self.rnea = partial(pin.rnea, model, data)
        self.nle = partial(pin.nonLinearEffects, model, data)
        self.gravity = partial(pin.computeGeneralizedGravity, model, data)
        self.aba = partial(pin.aba, model, data)
        if payload:
            self._frame = base.tool_frame_id
            self._joint = model.frames[self._frame].parentJoint
            self._base_inertia = model.inertias[self._joint].copy()
            self._payload = 0.0
        if robot.is_vector_space:
            self.integrate = np.add
            self.difference = _vector_difference
        else:
            self.integrate = partial(pin.integrate, model)
            self.difference = partial(pin.difference, model)

    def concat(self, *parts: Any) -> np.ndarray:
        return np.concatenate([np.atleast_1d(p) for p in parts])

    def mass(self, q: np.ndarray) -> np.ndarray:
        # Pinocchio fills the upper triangle; the lower one is mirrored by index (np.triu builds masks
        # at each call, a tenth of a Python-engine sample of a law that uses M).
        M: np.ndarray = pin.crba(self._model, self._data, q).copy()
        M[self._lower] = M.T[self._lower]
        return M

    def mass_inverse(self, q: np.ndarray) -> np.ndarray:
        Mi: np.ndarray = pin.computeMinverse(self._model, self._data, q).copy()
        Mi[self._lower] = Mi.T[self._lower]
        return Mi

    def coriolis(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        C: np.ndarray = pin.computeCoriolisMatrix(self._model, self._data, q, v).copy()
        return C

    def frame_placement(self, q: np.ndarray, frame: str | None = None) -> tuple[np.ndarray, np.ndarray]:
        fid = self.frame_id(frame)
        pin.forwardKinematics(self._model, self._data, q)
        X = pin.updateFramePlacement(self._model, self._data, fid)
        return X.translation.copy(), X.rotation.copy()

    def frame_jacobian(self, q: np.ndarray, frame: str | None = None) -> np.ndarray:
        fid = self.frame_id(frame)
        J = pin.computeFrameJacobian(self._model, self._data, q, fid, _WORLD_ALIGNED)
        out: np.ndarray = np.reshape(J, (6, self.nv))  # Pinocchio gives a one-joint arm's as a vector (6,)
        return out

    def frame_jdot_v(self, q: np.ndarray, v: np.ndarray, frame: str | None = None) -> np.ndarray:
        fid = self.frame_id(frame)
        pin.forwardKinematics(self._model, self._data, q, v, np.zeros(self.nv))
        a: np.ndarray = pin.getFrameClassicalAcceleration(self._model, self._data, fid, _WORLD_ALIGNED).vector
        return a

    def forward_dynamics(self, payload_kg: float) -> Any:
        if payload_kg != self._payload:
            self._model.inertias[self._joint] = self._base_inertia.copy()
            if payload_kg > 0:
                add_point_mass(self._model, self._frame, float(payload_kg))
            self._payload = payload_kg
        return self.aba


_WORLD_ALIGNED = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


def _vector_difference(q0: np.ndarray, q1: np.ndarray) -> np.ndarray:
    out: np.ndarray = q1 - q0
    return out


# ----------------------------------------------------------------- states
def state_sizes(state: Any) -> Any:
    """The structure of a state: None, the size of a vector, or a tuple of structures."""
    if state is None:
        return None
    if isinstance(state, tuple | list):
        return tuple(state_sizes(s) for s in state)
    shape = getattr(state, "shape", ())
    return int(np.prod(shape)) if len(shape) else 1


def flatten_state(ops: Backend, state: Any) -> Any:
    """All the vectors of a state, one after the other (an empty vector for None)."""
    leaves: list[Any] = []

    def walk(s: Any) -> None:
        if s is None:
            return
        if isinstance(s, tuple | list):
            for x in s:
                walk(x)
        else:
            leaves.append(s)

    walk(state)
    if not leaves:
        return ops.zeros(0)
    return ops.concat(*leaves) if len(leaves) > 1 else leaves[0]


def unflatten_state(flat: Any, sizes: Any) -> Any:
    """The state of structure ``sizes`` (from :func:`state_sizes`) from its flat vector."""
    position = 0

    def build(s: Any) -> Any:
        nonlocal position
        if s is None:
            return None
        if isinstance(s, tuple):
            return tuple(build(x) for x in s)
        part = flat[position : position + s]
        position += s
        return part

    return build(sizes)


# ------------------------------------------------------------ measurement
class Measurement:
    """What an observer is given at one sample: exactly what it declares in ``reads``.

    Args:
        reads: The observer's declaration (a subset of :data:`READS`).
        position: The measured configuration y [nq] (noise and quantization applied).
        velocity: The velocity sensor's reading [nv], given only for ``"velocity_sensor"``.
        true_q: The plant's configuration [nq], given only for ``"truth"``.
        true_v: The plant's velocity [nv], given only for ``"truth"``.
    """

    __slots__ = ("_true_q", "_true_v", "_velocity", "position", "reads")

    def __init__(
        self,
        reads: frozenset[str],
        position: Any,
        velocity: Any = None,
        true_q: Any = None,
        true_v: Any = None,
    ) -> None:
        self.reads = reads
        self.position = position
        self._velocity = None if velocity is None or "velocity_sensor" not in reads else velocity
        if true_q is None or "truth" not in reads:
            self._true_q = self._true_v = None
        else:
            self._true_q, self._true_v = true_q, true_v

    @property
    def velocity(self) -> Any:
        """The velocity sensor's reading [nv] (only for observers that read ``"velocity_sensor"``)."""
        if self._velocity is None:
            raise UndeclaredReadError("velocity_sensor", self.reads)
        return self._velocity

    @property
    def true_q(self) -> Any:
        """The plant's configuration [nq] (oracles only: ``"truth"`` in reads)."""
        if self._true_q is None:
            raise UndeclaredReadError("truth", self.reads)
        return self._true_q

    @property
    def true_v(self) -> Any:
        """The plant's velocity [nv] (oracles only: ``"truth"`` in reads)."""
        if self._true_v is None:
            raise UndeclaredReadError("truth", self.reads)
        return self._true_v
