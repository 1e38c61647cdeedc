"""The compiled rollout's library called through ctypes on numpy buffers, and the engine it makes.

:class:`BatchedRollout` calls the generated C of B lanes (:mod:`sensorless_ctrl.native.batched_c`)
directly, without copies; :class:`CompiledEngine` is a loaded library with its layout.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = [
    "BatchedRollout",
    "CompiledEngine",
]


class BatchedRollout:
    """Calls the generated C rollout of B lanes directly through ctypes, on numpy buffers (no copies)."""

    def __init__(self, library: Path) -> None:
        import ctypes

        self._ct = ctypes
        self.lib = ctypes.CDLL(str(library))
        ll = ctypes.c_longlong
        sizes = [ll(), ll(), ll()]
        self.lib.rollout_sizes(*(ctypes.byref(x) for x in sizes))
        self.n_state, self.n_u, self.n_out = (int(x.value) for x in sizes)
        self.lanes = int(self.lib.rollout_batch())
        dp = ctypes.POINTER(ctypes.c_double)
        self.lib.rollout.argtypes = [dp, dp, dp, dp, ll]
        self.lib.rollout.restype = ctypes.c_int
        self.n_acc = 0
        if hasattr(self.lib, "rollout_metrics"):
            lp = ctypes.POINTER(ll)
            self.lib.rollout_metrics.argtypes = [dp, dp, dp, dp, ll, ctypes.c_int, ll, lp, dp, dp, dp]
            self.lib.rollout_metrics.restype = ctypes.c_int
            self.n_acc = int(self.lib.rollout_acc_size())
        self.streams = hasattr(self.lib, "rollout_stream")
        self.gaussian = self.streams and bool(self.lib.rollout_gaussian())
        if self.streams:
            vp = ctypes.c_void_p
            self.lib.rollout_stream.argtypes = [dp, dp, ll, ll, vp, vp, vp, dp, dp, vp, vp, ll]
            self.lib.rollout_stream.restype = ctypes.c_int

    def __call__(self, x0: np.ndarray, U: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Advance the lanes: x0 (n_state, B), U (steps, n_u, B) → x_end (n_state, B), Y (steps, n_out, B)."""
        dp = self._ct.POINTER(self._ct.c_double)
        B = self.lanes
        x0 = np.ascontiguousarray(x0, dtype=float).reshape(self.n_state, B)
        U = np.ascontiguousarray(U, dtype=float).reshape(-1, self.n_u, B)
        x_end = np.empty((self.n_state, B))
        Y = np.empty((U.shape[0], self.n_out, B))
        status = self.lib.rollout(
            x0.ctypes.data_as(dp), U.ctypes.data_as(dp), x_end.ctypes.data_as(dp), Y.ctypes.data_as(dp), U.shape[0]
        )
        if status != 0:
            raise RuntimeError(f"the compiled rollout returned {status}")
        return x_end, Y

    def with_metrics(
        self,
        x0: np.ndarray,
        U: np.ndarray,
        acc: np.ndarray,
        k0: int,
        n_valid: np.ndarray,
        par: np.ndarray,
        store: bool,
        env: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """As :meth:`__call__`, every lane's metrics accumulated into ``acc`` (n_acc, B) in place.

        ``k0`` is the index of U's first row in the run, ``n_valid`` (B,) each lane's number of
        samples, ``par`` (N_PAR, B) each lane's parameters (:data:`~sensorless_ctrl.native.batched_c.PAR_ROWS`);
        ``env`` (rows, nv, B), if given, receives the max |e| over each envelope window; without
        ``store`` the outputs are not kept (Y is one row).
        """
        ct = self._ct
        dp, lp = ct.POINTER(ct.c_double), ct.POINTER(ct.c_longlong)
        B = self.lanes
        x0 = np.ascontiguousarray(x0, dtype=float).reshape(self.n_state, B)
        U = np.ascontiguousarray(U, dtype=float).reshape(-1, self.n_u, B)
        x_end = np.empty((self.n_state, B))
        Y = np.empty((U.shape[0] if store else 1, self.n_out, B))
        n_valid = np.ascontiguousarray(n_valid, dtype=np.int64)
        par = np.ascontiguousarray(par, dtype=float)
        status = self.lib.rollout_metrics(
            x0.ctypes.data_as(dp),
            U.ctypes.data_as(dp),
            x_end.ctypes.data_as(dp),
            Y.ctypes.data_as(dp),
            U.shape[0],
            int(store),
            int(k0),
            n_valid.ctypes.data_as(lp),
            par.ctypes.data_as(dp),
            acc.ctypes.data_as(dp),
            None if env is None else env.ctypes.data_as(dp),
        )
        if status != 0:
            raise RuntimeError(f"the compiled rollout returned {status}")
        return x_end, Y

    def stream(
        self,
        x0: np.ndarray,
        k0: int,
        n_steps: int,
        lanes: tuple[np.ndarray, np.ndarray, np.ndarray],
        par: np.ndarray,
        acc: np.ndarray,
        env: np.ndarray | None = None,
        history: tuple[np.ndarray, int] | None = None,
    ) -> np.ndarray:
        """Advance the lanes ``n_steps`` samples from sample ``k0``, each sample's inputs made in C.

        ``lanes`` are the lanes' input arrays (P, I, F) of :func:`~sensorless_ctrl.engine.feed.lane_arrays`;
        the metrics accumulate into ``acc`` (as :meth:`with_metrics`); ``history`` (Y, every), if
        given, receives the outputs of the samples whose index is a multiple of ``every``. Returns x_end.
        """
        ct = self._ct
        dp = ct.POINTER(ct.c_double)
        B = self.lanes
        x0 = np.ascontiguousarray(x0, dtype=float).reshape(self.n_state, B)
        x_end = np.empty((self.n_state, B))
        P, I_, F = lanes
        Y, every = history if history is not None else (None, 1)
        status = self.lib.rollout_stream(
            x0.ctypes.data_as(dp),
            x_end.ctypes.data_as(dp),
            int(k0),
            int(n_steps),
            P.ctypes.data,
            I_.ctypes.data,
            F.ctypes.data,
            np.ascontiguousarray(par, dtype=float).ctypes.data_as(dp),
            acc.ctypes.data_as(dp),
            None if env is None else env.ctypes.data,
            None if Y is None else Y.ctypes.data,
            int(every),
        )
        if status != 0:
            raise RuntimeError(f"the compiled rollout returned {status}")
        return x_end


@dataclass(frozen=True, eq=False)
class CompiledEngine:
    """A compiled rollout of B runs at once (B = :attr:`lanes`), any number of samples per call.

    Attributes:
        rollout: The library's rollout: (x0 (n_state, B), U (steps, n_u, B)) → (x_end, Y (steps, n_out, B)).
        n_state: Size of x.
        n_out: Size of one sample's outputs.
        layout: Offsets of the parts of x and of the outputs.
        lanes: B, the runs advanced together.
        library: The shared library.
        compile_s: Seconds spent generating and compiling (0 when it came from the cache).
    """

    rollout: BatchedRollout
    n_state: int
    n_out: int
    layout: dict[str, tuple[int, int]]
    lanes: int
    library: Path
    compile_s: float
