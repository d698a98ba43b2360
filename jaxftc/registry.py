"""Named kinds: the one mechanism by which plants, controllers, observers and residual
generators are found by name (a scenario's ``plant.kind``, ``loop.controller``, ...).

A kind comes from one of three places, and its origin is kept for messages:

- **built-in**: registered by jaxftc's own modules;
- **entry point**: an installed package declares it in its metadata, in the group
  ``jaxftc.<group>`` (for example ``[project.entry-points."jaxftc.plants"] vessel =
  "mypkg.vessel:make_vessel"``), the way pytest finds its plugins; loaded on first use;
- **plugin file**: a Python file the user names explicitly, on the command line
  (``jaxftc --plugin vessel.py ...``) or in the environment (``JAXFTC_PLUGINS``, paths
  separated by ``os.pathsep``); importing it runs its ``@jaxftc.registry.PLANTS.register(...)``
  (or the group's own decorator) calls.

Scenario files stay data: they name kinds, never modules, so reading one imports nothing.

Usage::

    from jaxftc.registry import PLANTS

    @PLANTS.register("vessel")
    def make_vessel(mass: float = 30.0, ...) -> ELPlant: ...

    PLANTS.get("vessel")          # the factory; UnknownKindError lists what is registered
    PLANTS.entries()              # {name: Entry(name, obj, origin)}
"""

from __future__ import annotations

import dataclasses
import hashlib
import importlib.metadata
import importlib.util
import os
import sys
import threading
import traceback
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

from jaxftc.errors import PluginError, UnknownKindError

#: the environment variable naming plugin files (``os.pathsep``-separated paths)
PLUGINS_ENV = "JAXFTC_PLUGINS"

#: the groups: each is a :class:`Registry`, entry-point group ``jaxftc.<name>``
GROUPS = ("plants", "controllers", "observers", "residuals")


@dataclasses.dataclass(frozen=True)
class Entry:
    """One registered kind: its ``name``, the registered object and where it came from
    (``"built-in (module)"``, ``"entry point name = value (package dist)"`` or ``"plugin
    file PATH"``)."""

    name: str
    obj: Any
    origin: str


class Registry:
    """The kinds of one group (:data:`GROUPS`), by name.

    ``check(obj)`` (optional) is applied to every registered object; it returns an error
    message for an object of the wrong sort (``None`` when it is fine).
    """

    def __init__(self, group: str, *, what: str, builtins: Iterable[str] = (),
                 check: Callable[[Any], str | None] | None = None, how: str | None = None):
        self.group = group
        self.how = how or f"@jaxftc.registry.{group.upper()}.register"  # in messages
        self.what = what
        self._builtins = tuple(builtins)  # modules that register the built-in kinds
        self._check = check
        self._entries: dict[str, Entry] = {}
        self._loaded_builtins = False
        self._loaded_entry_points = False
        self._lock = threading.RLock()

    # -- registering ---------------------------------------------------------------------
    def register(self, name: str, obj: Any = None, *, origin: str | None = None):
        """Register ``obj`` as kind ``name``; without ``obj``, a decorator. The origin is
        the plugin file being loaded, else ``built-in (module)`` for jaxftc's own modules,
        else ``module``."""
        if not isinstance(name, str) or not name.strip():
            raise PluginError(f"{self.what} kind name must be a non-empty string, got "
                              f"{name!r}")

        def deco(o):
            self._add(name, o, origin or _current_origin(o))
            return o

        return deco if obj is None else deco(obj)

    def _add(self, name: str, obj: Any, origin: str) -> None:
        if self._check is not None:
            bad = self._check(obj)
            if bad:
                raise PluginError(f"{self.what} kind {name!r} ({origin}): {bad}")
        with self._lock:
            old = self._entries.get(name)
            if old is not None and old.obj is not obj:
                raise PluginError(f"{self.what} kind {name!r} is registered twice: by "
                                  f"{old.origin} and by {origin}; rename one of them")
            self._entries[name] = Entry(name, obj, origin)

    def unregister(self, name: str) -> None:
        """Forget kind ``name`` (tests; a built-in comes back on the next lookup only if its
        module is re-imported)."""
        with self._lock:
            self._entries.pop(name, None)

    # -- looking up ----------------------------------------------------------------------
    def _ensure(self) -> None:
        with self._lock:
            if not self._loaded_builtins:
                self._loaded_builtins = True
                for mod in self._builtins:
                    importlib.import_module(mod)
            if not self._loaded_entry_points:
                self._loaded_entry_points = True
                _load_entry_points(self)
            load_env_plugins()

    def entries(self) -> dict[str, Entry]:
        """Every registered kind, by name (built-ins, entry points and plugin files)."""
        self._ensure()
        with self._lock:
            return dict(sorted(self._entries.items()))

    def names(self) -> list[str]:
        return list(self.entries())

    def get(self, name: str, *, key: str | None = None) -> Any:
        """The object registered as ``name``; :class:`UnknownKindError` names ``key`` (the
        scenario key that asked, e.g. ``"plant.kind"``), lists the registered kinds with
        their origins and says how to add one."""
        ent = self.entries()
        if name in ent:
            return ent[name].obj
        listing = "; ".join(f"{e.name!r} ({e.origin})" for e in ent.values()) or "none"
        where = f"{key} = {name!r}" if key else f"{self.what} kind {name!r}"
        raise UnknownKindError(
            f"{where}: no such {self.what} kind; registered: {listing}. A kind of your own "
            f"comes from a plugin file (jaxftc --plugin FILE.py, or {PLUGINS_ENV}=FILE.py) "
            f"that registers it with {self.how}({name!r}), or from an installed package's "
            f"entry point in the group 'jaxftc.{self.group}'")

    def origin(self, name: str) -> str:
        return self.entries()[name].origin

    def __contains__(self, name: object) -> bool:
        return name in self.entries()


# -- where a registration comes from -------------------------------------------------------
_LOADING: list[str] = []  # the plugin files being imported (innermost last)
_LOADED_FILES: dict[str, str] = {}  # resolved path -> module name
_ENV_SEEN: str | None = None


def _current_origin(obj: Any) -> str:
    # jaxftc's own modules first: a plugin file's import of jaxftc.plants registers the
    # built-ins while the file is loading
    mod = getattr(obj, "__module__", None) or "?"
    if mod == "jaxftc" or mod.startswith("jaxftc."):
        return f"built-in ({mod})"
    if _LOADING:
        return f"plugin file {_LOADING[-1]}"
    return f"module {mod}"


def load_plugin(path: str | os.PathLike, *, option: str = "--plugin") -> str:
    """Import the Python file ``path`` once (its registrations run); returns its module
    name. A missing file, a file that is not ``.py`` or one that fails to import raises
    :class:`PluginError` naming ``option``, the file and the error (with its line)."""
    p = Path(path).expanduser()
    if p.is_dir():
        raise PluginError(f"{option} {path}: is a folder, not a file (give the path of the Python "
                          "file that registers your kinds)")
    if not p.is_file():
        raise PluginError(f"{option} {path}: no such file (give the path of a Python file that "
                          "registers your kinds)")
    if p.suffix != ".py":
        raise PluginError(f"{option} {path}: not a .py file (a plugin is a Python module)")
    key = str(p.resolve())
    if key in _LOADED_FILES:
        return _LOADED_FILES[key]
    name = f"jaxftc_plugin_{_ident(p.stem)}_{hashlib.sha1(key.encode()).hexdigest()[:8]}"
    spec = importlib.util.spec_from_file_location(name, p)
    if spec is None or spec.loader is None:  # pragma: no cover (a .py file always has one)
        raise PluginError(f"{option} {path}: cannot be imported as a module")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    _LOADING.append(key)
    try:
        spec.loader.exec_module(mod)
    except PluginError:
        sys.modules.pop(name, None)
        raise
    except BaseException as e:  # noqa: BLE001  (a plugin's own error, whatever it is)
        sys.modules.pop(name, None)
        if isinstance(e, KeyboardInterrupt | SystemExit):
            raise
        tb = traceback.extract_tb(e.__traceback__)
        at = next((f"line {f.lineno}" for f in reversed(tb) if f.filename == str(p)), "")
        raise PluginError(f"{option} {path}: the plugin failed to import"
                          f"{' at ' + at if at else ''}: {type(e).__name__}: {e}") from None
    finally:
        _LOADING.pop()
    _LOADED_FILES[key] = name
    return name


def load_plugins(paths: Iterable[str | os.PathLike], *, option: str = "--plugin") -> None:
    """:func:`load_plugin` for each path, in order."""
    for p in paths:
        load_plugin(p, option=option)


def load_env_plugins() -> None:
    """The files of :data:`PLUGINS_ENV`, once per value of the variable."""
    global _ENV_SEEN
    val = os.environ.get(PLUGINS_ENV, "")
    if val == _ENV_SEEN:
        return
    _ENV_SEEN = val
    load_plugins((s for s in val.split(os.pathsep) if s.strip()), option=PLUGINS_ENV)


def _load_entry_points(reg: Registry) -> None:
    group = f"jaxftc.{reg.group}"
    for ep in importlib.metadata.entry_points(group=group):
        dist = getattr(getattr(ep, "dist", None), "name", None)
        origin = f"entry point {ep.name} = {ep.value}" + (f" (package {dist})" if dist else "")
        try:
            obj = ep.load()
        except Exception as e:  # noqa: BLE001  (an installed package's own error)
            raise PluginError(f"{origin}, group {group!r}: failed to load: "
                              f"{type(e).__name__}: {e}") from None
        reg._add(ep.name, obj, origin)


def _ident(s: str) -> str:
    return "".join(c if c.isalnum() else "_" for c in s) or "plugin"


def _protocol(kind: str, cls: str, how: str) -> Callable[[Any], str | None]:
    """A check that the object follows the ``kind`` protocol (its class sets
    ``__jaxftc_protocol__ = kind``)."""

    def check(obj: Any) -> str | None:
        if getattr(type(obj), "__jaxftc_protocol__", None) == kind:
            return None
        return (f"registered object {obj!r} is not a {cls}; register one with {how}")

    return check


def _callable(obj: Any) -> str | None:
    return None if callable(obj) else f"registered object {obj!r} is not callable"


#: plant factories: ``factory(**params) -> ELPlant``, params from the scenario's [plant] table
PLANTS = Registry("plants", what="plant", builtins=("jaxftc.plants",), check=_callable)
#: controllers (the controller protocol of :mod:`jaxftc.controllers`)
CONTROLLERS = Registry("controllers", what="controller", builtins=("jaxftc.controllers",),
                       check=_protocol("controller", "jaxftc.controllers.Controller",
                                       "@jaxftc.controllers.register(name, params=...)"),
                       how="@jaxftc.controllers.register")
#: observers (the observer protocol of :mod:`jaxftc.observers`)
OBSERVERS = Registry("observers", what="observer",
                     builtins=("jaxftc.observers", "jaxftc.detectors.active"),
                     check=_protocol("observer", "jaxftc.observers.Observer",
                                     "jaxftc.observers.register_observer(name, estimate, rhs)"),
                     how="jaxftc.observers.register_observer")
#: residual generators
RESIDUALS = Registry("residuals", what="residual", builtins=("jaxftc.observers",),
                     check=_protocol("residual", "jaxftc.observers.Residual",
                                     "jaxftc.observers.register_residual(name, rhs)"),
                     how="jaxftc.observers.register_residual")

REGISTRIES = {"plants": PLANTS, "controllers": CONTROLLERS, "observers": OBSERVERS,
              "residuals": RESIDUALS}
