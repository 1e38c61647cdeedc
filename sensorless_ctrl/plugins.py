"""Plugins: modules that register a user's laws (observers, controllers) for scenarios and the command line.

A law registers itself with a decorator (``@CONTROLLERS.register("slotine_li")``) when its module
is imported. A plugin is such a module, named in one of three ways:

* in a scenario file, ``plugins = ["my_laws.py", "my_package.laws"]`` (a file's path is resolved
  against the scenario file's folder);
* on the command line, ``--plugin FILE|MODULE`` (``run``, ``bench``, ``sweep``, ``tune``, ``check``,
  ``export``, ``deploy``, ``list``);
* by an installed package, through the entry-point group :data:`ENTRY_POINT_GROUP`
  (``[project.entry-points."sensorless_ctrl.plugins"] my_laws = "my_package.laws"``), loaded the first
  time a registry is read.

A plugin is imported once per process, however often it is named; sweep workers (forked or on a
Dask cluster) import the plugins of their parent before they run anything. Python's own import
machinery does the work (:mod:`importlib`): a file is loaded as a module of its own name, with its
folder on ``sys.path`` so that it may import its neighbours.
"""

from __future__ import annotations

import hashlib
import importlib
import importlib.metadata
import importlib.util
import sys
import traceback
from collections.abc import Iterable
from pathlib import Path

from sensorless_ctrl.errors import PluginError

__all__ = ["ENTRY_POINT_GROUP", "load_entry_points", "load_plugin", "load_plugins", "loaded_plugins"]

#: The entry-point group through which an installed package registers its laws.
ENTRY_POINT_GROUP = "sensorless_ctrl.plugins"

#: Plugins imported in this process, in order (resolved file paths and module names).
_LOADED: dict[str, str] = {}
_ENTRY_POINTS_LOADED = False


def loaded_plugins() -> list[str]:
    """The plugins imported in this process (file paths resolved), in the order they were imported."""
    return list(_LOADED)


def _is_file(entry: str) -> bool:
    return entry.endswith(".py") or "/" in entry or "\\" in entry


def load_plugin(entry: str, folder: str | Path | None = None) -> str:
    """Import one plugin: a ``.py`` file (relative to ``folder``, default the current directory) or a module name.

    Returns:
        The plugin's key: the resolved file path, or the module name.

    Raises:
        PluginError: The file does not exist, or importing it raised (the message names the plugin
            and the cause, with the line that raised).
    """
    if not isinstance(entry, str) or not entry.strip():
        raise PluginError(f"a plugin is a .py file or a module name, not {entry!r}")
    entry = entry.strip()
    if _is_file(entry):
        path = Path(entry).expanduser()
        if not path.is_absolute():
            path = Path(folder or ".") / path
        path = path.resolve()
        key = str(path)
        if key in _LOADED:
            return key
        if path.is_dir():
            raise PluginError(
                f"plugin {str(path)!r} is a folder (named as {entry!r}): a plugin is a .py file, or the name of "
                "an installed module"
            )
        if not path.is_file():
            raise PluginError(f"plugin file {str(path)!r} does not exist (named as {entry!r})")
        digest = hashlib.sha1(key.encode()).hexdigest()[:8]
        name = f"sensorless_ctrl_plugin_{path.stem}_{digest}"
        spec = importlib.util.spec_from_file_location(name, path)
        if spec is None or spec.loader is None:
            raise PluginError(f"plugin file {key!r} cannot be imported as a Python module")
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        added = str(path.parent) not in sys.path
        if added:
            sys.path.insert(0, str(path.parent))
        try:
            spec.loader.exec_module(module)
        except BaseException as exc:
            del sys.modules[name]
            if isinstance(exc, KeyboardInterrupt):
                raise
            if isinstance(exc, SystemExit):
                raise _exited(key, exc) from None
            raise PluginError(f"plugin {key!r} failed to import: {_cause(exc)}") from exc
        _LOADED[key] = name
        return key
    if entry in _LOADED:
        return entry
    try:
        importlib.import_module(entry)
    except ModuleNotFoundError as exc:
        here = Path(folder or ".") / entry
        if here.is_dir():
            raise PluginError(
                f"plugin {entry!r} is a folder ({str(here.resolve())!r}), not an installed module: a plugin is a .py "
                "file, or the name of an installed module"
            ) from None
        if exc.name and (entry == exc.name or entry.startswith(exc.name + ".")):
            raise PluginError(
                f"plugin module {entry!r} is not installed (no module named {exc.name!r}); "
                "give a .py file's path, or install the package"
            ) from exc
        raise PluginError(f"plugin {entry!r} failed to import: {_cause(exc)}") from exc
    except SystemExit as exc:
        raise _exited(entry, exc) from None
    except Exception as exc:
        raise PluginError(f"plugin {entry!r} failed to import: {_cause(exc)}") from exc
    _LOADED[entry] = entry
    return entry


def _exited(key: str, exc: SystemExit) -> PluginError:
    """The error of a plugin that ended the program while it was imported (``sys.exit``, ``exit()``)."""
    return PluginError(
        f"plugin {key!r} called sys.exit({exc.code!r}) while it was imported: a plugin defines laws and must not "
        "end the program (remove the call, or put it under if __name__ == '__main__')"
    )


def load_plugins(entries: Iterable[str], folder: str | Path | None = None) -> list[str]:
    """Import each plugin (see :func:`load_plugin`); returns their keys."""
    return [load_plugin(e, folder) for e in entries]


def load_entry_points() -> list[str]:
    """Import the plugins installed packages declare in :data:`ENTRY_POINT_GROUP` (once per process).

    Raises:
        PluginError: One of them fails to import (named with its distribution).
    """
    global _ENTRY_POINTS_LOADED
    if _ENTRY_POINTS_LOADED:
        return []
    _ENTRY_POINTS_LOADED = True
    out = []
    for ep in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP):
        if ep.value in _LOADED:
            continue
        try:
            ep.load()
        except SystemExit as exc:
            raise _exited(f"{ep.name} ({ep.value})", exc) from None
        except Exception as exc:
            dist = getattr(ep.dist, "name", "?")
            raise PluginError(
                f"plugin {ep.name!r} of the installed package {dist!r} (entry point {ep.value!r} "
                f"in group {ENTRY_POINT_GROUP!r}) failed to import: {_cause(exc)}"
            ) from exc
        _LOADED[ep.value] = ep.value
        out.append(ep.value)
    return out


def _cause(exc: BaseException) -> str:
    """``Type: message (file:line)`` of the innermost frame that raised."""
    frames = traceback.extract_tb(exc.__traceback__)
    where = f" ({Path(frames[-1].filename).name}:{frames[-1].lineno})" if frames else ""
    return f"{type(exc).__name__}: {exc}{where}"
