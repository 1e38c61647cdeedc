"""One way to run many scenarios: a bounded build cache, batches by compiled library, and a record store.

Sweeps, the study and the benchmark all run many scenarios in worker processes; this module
is what they share:

- :data:`BUILD_CACHE`, a worker's robots and references (their IK is the costly part), built
  once per process and bounded (:class:`BuildCache`, least recently used out first);
- :func:`execute`: the cases built, grouped by the compiled library their parts need, each
  group advanced :func:`lanes_for` runs at a time (a lane computes exactly what a single run
  computes, so a record never depends on its batch), the others run alone, and each group's
  wall time shared among its members;
- :class:`RecordStore`: each finished run's record kept as one JSON file written whole, read
  back only when it is whole and is the record asked for, so that an interrupted command
  resumes where it stopped.
"""

from __future__ import annotations

import json
import time
from collections import OrderedDict
from collections.abc import Callable, Iterator, MutableMapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

from sensorless_ctrl.errors import SensorlessCtrlError
from sensorless_ctrl.outputs import checkpoint, write_text_atomic
from sensorless_ctrl.run import Run
from sensorless_ctrl.scenario import BuiltScenario, Scenario

__all__ = ["BUILD_CACHE", "BuildCache", "Member", "RecordStore", "execute", "lanes_for"]

C = TypeVar("C")
R = TypeVar("R")


class BuildCache(MutableMapping[str, Any]):
    """What :meth:`Scenario.build <sensorless_ctrl.scenario.Scenario.build>` keeps between calls, bounded.

    At most ``limit`` entries; the least recently used goes first. Robots and references are
    never modified once built, so sharing them between runs is safe.
    """

    def __init__(self, limit: int = 64) -> None:
        self.limit = int(limit)
        self._items: OrderedDict[str, Any] = OrderedDict()

    def __getitem__(self, key: str) -> Any:
        value = self._items[key]
        self._items.move_to_end(key)
        return value

    def __setitem__(self, key: str, value: Any) -> None:
        self._items[key] = value
        self._items.move_to_end(key)
        while len(self._items) > self.limit:
            self._items.popitem(last=False)

    def __delitem__(self, key: str) -> None:
        del self._items[key]

    def __iter__(self) -> Iterator[str]:
        return iter(self._items)

    def __len__(self) -> int:
        return len(self._items)


#: The build cache of this process (a worker's): every batch executor of the package uses it.
BUILD_CACHE = BuildCache()


def lanes_for(n: int, cap: int | None = None) -> int:
    """The lanes a batch of ``n`` runs advances at: one for one or two runs, else as many as fit (at most ``cap``).

    One or two runs go one lane wide (cheaper to compile, and about as fast), more the smallest
    width of :data:`~sensorless_ctrl.engine.compiled.LANES` that holds them, at most the machine's
    preferred width, and at most ``cap`` (one of ``LANES``).
    """
    from sensorless_ctrl.engine.compiled import LANES, preferred_lanes  # CasADi: only for compiled runs

    if n <= 2:
        return 1
    width = next(b for b in LANES if b >= min(n, preferred_lanes()))
    return width if cap is None else min(int(cap), width)


@dataclass(frozen=True, eq=False)
class Member:
    """A case in a batch: its index among the cases, its scenario, its built parts, and its build time [s]."""

    index: int
    scenario: Scenario
    built: BuiltScenario
    build_s: float

    @property
    def run(self) -> Run:
        """Its :class:`~sensorless_ctrl.run.Run`."""
        return self.scenario.run_of(self.built)


def execute(
    cases: Sequence[C],
    scenario_of: Callable[[C], Scenario],
    *,
    batch: Callable[[list[Member], int], Sequence[Any]],
    finish: Callable[[Member, Any, float], R],
    alone: Callable[[int, Scenario | None, BuiltScenario | None, SensorlessCtrlError | None, float], R],
    fallback: Callable[[Member, SensorlessCtrlError, float], R],
    batchable: Callable[[Scenario], bool] | None = None,
    cap: int | None = None,
) -> list[R]:
    """The records of ``cases``, in their order: those whose parts share a compiled library run batched.

    Each case's scenario (``scenario_of``) is built with :data:`BUILD_CACHE`. A batchable one
    (``batchable``, default: all) whose parts compile joins the group of its library; each
    group runs as ``batch(members, lanes)``, which gives one outcome per member, and each
    member's record is ``finish(member, outcome, wall_s)``, its wall time being its build time
    plus its share of the group's. A case that cannot be batched (its scenario or build failed,
    its parts do not compile, or it is not batchable) is ``alone(index, scenario, built, error,
    wall_s)``; the members of a group whose batch raised are each ``fallback(member, error, wall_s)``.
    """
    records: list[R | None] = [None] * len(cases)
    groups: dict[str, list[Member]] = {}
    for i, c in enumerate(cases):
        start = time.perf_counter()
        scenario: Scenario | None = None
        built: BuiltScenario | None = None
        try:
            scenario = scenario_of(c)
            if batchable is None or batchable(scenario):
                built = scenario.build(cache=BUILD_CACHE)
                key = scenario.library_key(built)
                if key is not None:
                    groups.setdefault(key, []).append(Member(i, scenario, built, time.perf_counter() - start))
                    continue
        except SensorlessCtrlError as exc:
            records[i] = alone(i, scenario, built, exc, time.perf_counter() - start)
            continue
        records[i] = alone(i, scenario, built, None, time.perf_counter() - start)
    for members in groups.values():
        start = time.perf_counter()
        try:
            outs = list(batch(members, lanes_for(len(members), cap)))
        except SensorlessCtrlError as exc:  # no compiler, or a case the batch cannot take
            share = (time.perf_counter() - start) / len(members)
            for m in members:
                records[m.index] = fallback(m, exc, m.build_s + share)
            continue
        share = (time.perf_counter() - start) / len(members)
        for m, out in zip(members, outs):
            records[m.index] = finish(m, out, m.build_s + share)
    return [r for r in records if r is not None]


class RecordStore:
    """Finished runs' records in a folder, one JSON file each, written whole and read back checked.

    Args:
        folder: Where the records are kept (created).
        name: The file name of a record's key (relative to ``folder``; sub-folders are made).
        indent: JSON indentation of the files (None: one line).
        default: JSON encoder of values that are not JSON (``json.dumps``'s ``default``).
        point: The :func:`~sensorless_ctrl.outputs.checkpoint` named after a record is stored.
    """

    def __init__(
        self,
        folder: Path,
        name: Callable[[Any], str] = lambda key: f"{key}.json",
        indent: int | None = None,
        default: Callable[[Any], Any] | None = None,
        point: str = "run-stored",
    ) -> None:
        self.folder = Path(folder)
        self.point = point
        self.folder.mkdir(parents=True, exist_ok=True)
        self._name = name
        self.indent = indent
        self.default = default

    def path(self, key: Any) -> Path:
        """The file of ``key``'s record."""
        return self.folder / self._name(key)

    def load(self, key: Any, valid: Callable[[dict[str, Any]], bool] = lambda record: True) -> dict[str, Any] | None:
        """``key``'s record; None if there is none, or it is damaged or not ``valid`` (the run is then done again)."""
        try:
            record = json.loads(self.path(key).read_text(encoding="utf-8"))
        except (OSError, ValueError):
            return None
        return record if isinstance(record, dict) and valid(record) else None

    def store(self, key: Any, record: dict[str, Any]) -> Path:
        """Keep ``key``'s record (atomically: a reader finds the whole record or none)."""
        path = self.path(key)
        path.parent.mkdir(parents=True, exist_ok=True)
        write_text_atomic(path, json.dumps(record, indent=self.indent, default=self.default))
        checkpoint(self.point)
        return path

    def count(self) -> int:
        """How many records the folder holds."""
        return sum(1 for _ in self.folder.rglob("*.json"))
