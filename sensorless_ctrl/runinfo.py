"""What a result says about its run: :class:`RunInfo`, typed and immutable.

A :class:`~sensorless_ctrl.simulate.SimulationResult` carries one as ``meta``. It reads like the
dictionary it replaces (``meta["engine"]``, ``meta.get("label")``, ``"label" in meta``) and has
typed attributes (``meta.engine``); it cannot be changed in place: a later stage that adds to
it (a label, the reason for an engine fallback) makes a changed copy with :meth:`RunInfo.replace`
(or ``result.with_meta(...)``), so that a result never changes under the code that holds it.
Nested tables are frozen too (read-only mappings and tuples).
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from types import MappingProxyType
from typing import Any

__all__ = ["RunInfo"]


def _freeze(value: Any) -> Any:
    if isinstance(value, Mapping):
        return MappingProxyType({str(k): _freeze(v) for k, v in value.items()})
    if isinstance(value, list | tuple):
        return tuple(_freeze(v) for v in value)
    return value


def _thaw(value: Any) -> Any:
    if isinstance(value, Mapping):
        return {k: _thaw(v) for k, v in value.items()}
    if isinstance(value, tuple):
        return [_thaw(v) for v in value]
    return value


class RunInfo(Mapping[str, Any]):
    """The description of a run: robot, parts, steps, seed, engine, and what later stages added.

    Args:
        data: The entries (a result file's ``meta`` table, or another RunInfo).
        **changes: Entries to set on top of ``data``.
    """

    __slots__ = ("_data",)
    _data: Mapping[str, Any]

    def __init__(self, data: Mapping[str, Any] | None = None, **changes: Any) -> None:
        merged = {**dict(data or {}), **changes}
        object.__setattr__(self, "_data", MappingProxyType({k: _freeze(v) for k, v in merged.items()}))

    def __setattr__(self, name: str, value: Any) -> None:
        raise AttributeError(f"RunInfo is immutable: use .replace({name}=...)")

    def __getitem__(self, key: str) -> Any:
        return self._data[key]

    def __iter__(self) -> Iterator[str]:
        return iter(self._data)

    def __len__(self) -> int:
        return len(self._data)

    def __repr__(self) -> str:
        return f"RunInfo({dict(self._data)!r})"

    def replace(self, **changes: Any) -> RunInfo:
        """A copy with ``changes`` set."""
        return RunInfo(self._data, **changes)

    def to_dict(self) -> dict[str, Any]:
        """A plain, JSON-ready dictionary (lists and dicts)."""
        return {k: _thaw(v) for k, v in self._data.items()}

    # Typed views of the entries every run has (and of those later stages add).
    @property
    def robot(self) -> str:
        """The robot's name."""
        return str(self._data.get("robot", ""))

    @property
    def robot_source(self) -> str:
        """Where the robot was loaded from (a URDF path, ``example-robot-data:NAME``)."""
        return str(self._data.get("robot_source", ""))

    @property
    def tool_frame(self) -> str:
        """The tool frame."""
        return str(self._data.get("tool_frame", ""))

    @property
    def joint_names(self) -> tuple[str, ...]:
        """The joints, in order."""
        return tuple(self._data.get("joint_names", ()))

    @property
    def scenario(self) -> str:
        """The scenario's name ("" if the run was not made from a scenario)."""
        return str(self._data.get("scenario", ""))

    @property
    def engine(self) -> str:
        """The engine that ran it ("python" or "compiled")."""
        return str(self._data.get("engine", ""))

    @property
    def engine_note(self) -> str:
        """Why the run fell back to the Python engine ("" if it did not)."""
        return str(self._data.get("engine_note", ""))

    @property
    def label(self) -> str:
        """The label given by the benchmark or the command line ("" if none)."""
        return str(self._data.get("label", ""))

    @property
    def seed(self) -> int:
        """The noise seed."""
        return int(self._data.get("seed", 0))

    @property
    def h_s(self) -> float:
        """The integration step [s]."""
        return float(self._data.get("h_s", 0.0))

    @property
    def Ts_s(self) -> float:  # noqa: N802 - the sample time's name throughout the package
        """The sample time [s]."""
        return float(self._data.get("Ts_s", 0.0))

    @property
    def decimated_every(self) -> int:
        """1, or the step of the samples kept by :meth:`~sensorless_ctrl.simulate.SimulationResult.decimated`."""
        return int(self._data.get("decimated_every", 1))
