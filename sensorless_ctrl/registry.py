"""Name → class registries for observers, controllers and paths.

Classes register themselves with a decorator; the command line, scenario
files and :func:`sensorless_ctrl.list_components` read the registries. The first
read imports the plugins installed packages declare
(:func:`~sensorless_ctrl.plugins.load_entry_points`).
"""

from __future__ import annotations

import inspect
from collections.abc import Callable
from typing import Generic, TypeVar

from sensorless_ctrl.errors import UnknownNameError
from sensorless_ctrl.plugins import load_entry_points

__all__ = ["BOUND_PARAMETERS", "Registry", "user_parameters"]

#: Constructor parameters the toolkit itself binds (the robot and the sample time), not a user.
BOUND_PARAMETERS = ("self", "robot", "model", "dt_s")

T = TypeVar("T")


def user_parameters(cls: type) -> dict[str, inspect.Parameter]:
    """The constructor parameters of a component that a user sets (all but :data:`BOUND_PARAMETERS`)."""
    return {name: p for name, p in inspect.signature(cls).parameters.items() if name not in BOUND_PARAMETERS}


class Registry(Generic[T]):
    """A mapping from names to classes of one kind."""

    def __init__(self, kind: str) -> None:
        self.kind = kind
        self._items: dict[str, type[T]] = {}

    def register(self, name: str) -> Callable[[type[T]], type[T]]:
        """Decorator that registers a class under ``name``."""

        def decorate(cls: type[T]) -> type[T]:
            if name in self._items and self._items[name] is not cls:
                raise ValueError(f"{self.kind} {name!r} is registered twice")
            self._items[name] = cls
            # The name is set on the class itself: T (any class) declares no such attribute.
            cls.registered_name = name  # type: ignore[attr-defined]
            return cls

        return decorate

    def get(self, name: str) -> type[T]:
        """The class registered under ``name``."""
        load_entry_points()
        try:
            return self._items[name]
        except KeyError:
            raise UnknownNameError(self.kind, name, list(self._items)) from None

    def names(self) -> list[str]:
        """Registered names, sorted."""
        load_entry_points()
        return sorted(self._items)

    def __contains__(self, name: object) -> bool:
        load_entry_points()
        return name in self._items
