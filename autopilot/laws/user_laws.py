"""Your own depth controller (docs/controllers.md "Your own controller"): a class named on the command line
as ``module:Class``, ``path/to/file.py:Class`` or the name of a ``taipan.controllers`` entry point, loaded
here and registered beside the built-in laws (autopilot.laws.controllers.CONTROLLERS), so the autopilot, its
parameter table and every tool drive it as one of theirs.

The protocol: ``Class(rate_hz=..., **params)``; ``step(x, z_ref)`` with x = [w, q, theta, z] (SI, rad,
delta_s > 0 dives) returns the stern-plane command in rad, a float or a ``ControlOutput`` (delta_s, sigma,
u). Optional: ``PARAMS`` (a {NAME: default} dict or a tuple of ``Param``; they become autopilot parameters,
read and set over MAVLink), ``NAME``, ``VERSION``, ``reset()``, ``get_state()``/``set_state()``,
``set_params(values)`` and ``step_batch(x, z_ref)`` (x four arrays over a campaign's members).

A law is imported only because a user named it: never because a log or a parameter says so. The
autopilot numbers the law it was started with CTRL_TYPE len(CONTROLLER_NAMES) (9), the first value after
the built-in laws (MAVLink parameters are numbers).
"""
from __future__ import annotations

import hashlib
import importlib
import importlib.util
import inspect
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from autopilot.laws import controllers, depth_hold
from autopilot.laws.paper_laws import ControlOutput, DepthController, Param, _as_float, _as_floats

ENTRY_POINT_GROUP = "taipan.controllers"
NAME_MAX = 16   # a parameter name's MAVLink limit; a law's name is kept as short


@dataclass(frozen=True)
class LawInfo:
    name: str
    source: str            # what reloads it: "module:Class" or "/absolute/path.py:Class"
    version: str | None    # the class's VERSION, else its module's __version__, else its distribution's
    sha256: str | None     # of the file that defines the class (a replay notes when it changed)


_LOADED: dict[str, LawInfo] = {}     # name -> the registered user law
_BY_SOURCE: dict[str, str] = {}      # every spelling seen -> name


def is_spec(text: str) -> bool:
    """Whether `text` names a class to import (``module:Class``, ``file.py:Class``), not a registry name."""
    return ":" in text


def user_names() -> tuple[str, ...]:
    """The registered user laws, in the order they were loaded."""
    return tuple(_LOADED)


def info(name: str) -> LawInfo | None:
    """The registered user law `name`; None for a built-in law (or an unknown name)."""
    return _LOADED.get(name)


def source(name: str) -> str:
    """Where the registered user law `name` was loaded from (KeyError for any other name)."""
    return _LOADED[name].source


def law_record(name: str | None) -> dict | None:
    """What a log records of the user law `name` (None for a built-in law): its source, version, hash."""
    law = _LOADED.get(name or "")
    return None if law is None else {"name": law.name, "source": law.source, "version": law.version,
                                     "sha256": law.sha256}


def load(text: str) -> str:
    """The registry name of the controller `text`: a built-in name, a loaded law's name or spec, a spec to
    import, or a ``taipan.controllers`` entry point. ValueError in one line otherwise."""
    if text in controllers.CONTROLLERS:
        return text
    if text in _BY_SOURCE:
        return _BY_SOURCE[text]
    if is_spec(text):
        cls, source, version = _import_spec(text)
    else:
        cls, source, version = _entry_point(text)
    if source in _BY_SOURCE:
        _BY_SOURCE[text] = _BY_SOURCE[source]
        return _BY_SOURCE[source]
    name = register(cls, source, version)
    _BY_SOURCE[text] = name
    return name


def _import_spec(text: str):
    module_text, _, class_name = text.rpartition(":")
    if not module_text or not class_name.isidentifier():
        raise ValueError(f"controller {text!r}: expected module:Class or path/to/file.py:Class")
    if module_text.endswith(".py"):
        path = Path(module_text).expanduser().resolve()
        if not path.is_file():
            raise ValueError(f"controller {text!r}: no file {module_text}")
        source = f"{path}:{class_name}"
        module_name = "taipan_user_law_" + hashlib.sha256(str(path).encode()).hexdigest()[:12]
        module = sys.modules.get(module_name)
        if module is None:
            spec = importlib.util.spec_from_file_location(module_name, path)
            if spec is None or spec.loader is None:     # (a .py file always has its loader)
                raise ValueError(f"controller {text!r}: {path.name} cannot be imported")
            module = importlib.util.module_from_spec(spec)
            sys.modules[module_name] = module   # before executing it: dataclasses and pickling look it up
            try:
                spec.loader.exec_module(module)
            except Exception as exc:
                del sys.modules[module_name]
                raise ValueError(f"controller {text!r}: importing {path.name} raised "
                                 f"{type(exc).__name__}: {exc}") from None
    else:
        source = text
        try:
            module = importlib.import_module(module_text)
        except Exception as exc:   # noqa: BLE001 - any failure of the user's import, in one line
            raise ValueError(f"controller {text!r}: cannot import {module_text} ({type(exc).__name__}: {exc}); "
                             "a module must be installed or on PYTHONPATH") from None
    cls = getattr(module, class_name, None)
    if not isinstance(cls, type):
        raise ValueError(f"controller {text!r}: {module_text} has no class {class_name}")
    return cls, source, None


def _entry_point(name: str):
    from importlib.metadata import entry_points

    found = [ep for ep in entry_points(group=ENTRY_POINT_GROUP) if ep.name == name]
    if not found:
        known = sorted(controllers.CONTROLLERS) + sorted(ep.name for ep in entry_points(group=ENTRY_POINT_GROUP))
        raise ValueError(f"unknown controller {name!r}; known: {', '.join(known)}, or module:Class, "
                         "path/to/file.py:Class")
    ep = found[0]
    try:
        cls = ep.load()
    except Exception as exc:   # noqa: BLE001
        raise ValueError(f"controller {name!r}: entry point {ep.value} raised {type(exc).__name__}: {exc}") from None
    dist = getattr(ep, "dist", None)
    version = dist.version if dist is not None else None
    return cls, ep.value, version


def _declared_params(cls, name: str) -> tuple[Param, ...]:
    declared = getattr(cls, "PARAMS", ())
    if isinstance(declared, dict):
        params = tuple(Param(k, _as_float(k, v), lambda v: True, "finite", f"{name}: declared by the law")
                       for k, v in declared.items())
    else:
        params = tuple(declared)
        if not all(isinstance(p, Param) for p in params):
            raise ValueError(f"controller {name}: PARAMS must be a {{NAME: default}} dict or a tuple of Param")
    # An existing parameter may be shared (the paper's SMC_S1..4, FIN_MAX_DEG), with its default (the
    # autopilot's own parameters are checked likewise by autopilot.parameters.params, which imports this
    # module).
    defaults = {p.name: p.default for p in depth_hold.PARAMS}
    for cls_ in controllers.CONTROLLERS.values():
        defaults.update({p.name: p.default for p in cls_.PARAMS})
    for p in params:
        if not (0 < len(p.name) <= NAME_MAX and p.name.isascii() and p.name == p.name.upper()):
            raise ValueError(f"controller {name}: parameter {p.name!r} must be 1..{NAME_MAX} upper-case ASCII "
                             "characters (a MAVLink param_id)")
        if p.name in defaults and defaults[p.name] != p.default:
            raise ValueError(f"controller {name}: parameter {p.name} is already a parameter, default "
                             f"{defaults[p.name]:g}, not {p.default:g}: share its default or take another name")
    return params


def _version(cls, declared: str | None) -> str | None:
    for value in (getattr(cls, "VERSION", None), getattr(sys.modules.get(cls.__module__), "__version__", None),
                  declared):
        if value is not None:
            return str(value)
    return None


def _sha256(cls) -> str | None:
    try:
        source = inspect.getsourcefile(cls)
        return None if source is None else hashlib.sha256(Path(source).read_bytes()).hexdigest()
    except (TypeError, OSError):
        return None


def register(cls: type, source: str, version: str | None = None) -> str:
    """Register `cls` (the protocol above) as a depth law; its registry name. ValueError if it cannot be."""
    if not callable(getattr(cls, "step", None)):
        raise ValueError(f"controller {source}: {cls.__name__} has no step(x, z_ref) method")
    name = str(getattr(cls, "NAME", "") or cls.__name__.lower())
    if not (0 < len(name) <= NAME_MAX and name.isidentifier()):
        raise ValueError(f"controller {source}: name {name!r} must be an identifier of at most {NAME_MAX} characters")
    if name in controllers.CONTROLLERS:
        owner = known.source if (known := info(name)) else "a built-in law"
        raise ValueError(f"controller {source}: name {name!r} is taken (by {owner}); give the class another NAME")
    adapter = type(f"User_{name}", (UserLaw,), {"NAME": name, "PARAMS": _declared_params(cls, name), "LAW": cls})
    adapter(rate_hz=50.0)   # the law must build with its defaults, here, not at its first step
    controllers.CONTROLLERS[name] = adapter
    _LOADED[name] = LawInfo(name, source, _version(cls, version), _sha256(cls))
    _BY_SOURCE[source] = name
    return name


def forget(name: str) -> None:
    """Unregister a user law (tests that load one in their own process)."""
    if _LOADED.pop(name, None) is not None:
        del controllers.CONTROLLERS[name]
        for key in [k for k, v in _BY_SOURCE.items() if v == name]:
            del _BY_SOURCE[key]


class UserLaw(DepthController):
    """The registry's face of a user's class: validated parameters (its PARAMS' checks), the step's inputs
    checked as every law's, its output converted to a ControlOutput and refused unless finite, and any
    exception of the user's code turned into the ValueError the autopilot counts as a refused step."""

    LAW: type = object

    def __init__(self, rate_hz: float = 50.0, **params: float):
        # the user's instance: any class with step(x, z_ref) (set_params, get_state, set_state and reset are
        # optional, so looked for)
        self._user: Any = None
        super().__init__(rate_hz, **params)

    def _build(self, params):
        try:
            return self.LAW(rate_hz=self.rate_hz, **params)
        except ValueError as exc:
            raise ValueError(f"{self.NAME}: {exc}") from None
        except Exception as exc:   # noqa: BLE001 - the user's constructor, in one line
            raise ValueError(f"{self.NAME}: {self.LAW.__name__}(rate_hz, **params) raised "
                             f"{type(exc).__name__}: {exc}") from None

    def fresh(self):
        """A new instance of the user's class with this law's parameters (a campaign's batch)."""
        return self._build(self._params)

    def set_params(self, values) -> None:
        before = self._params
        super().set_params(values)   # names and the declared checks: raises with nothing changed
        if self._user is None:
            return
        changed = {k: v for k, v in self._params.items() if before.get(k) != v}
        try:
            if hasattr(self._user, "set_params"):
                self._user.set_params(changed)
            else:   # rebuilt with the new gains, keeping its state when it can give it
                law = self._build(self._params)
                if hasattr(self._user, "get_state") and hasattr(law, "set_state"):
                    law.set_state(self._user.get_state())
                self._user = law
        except ValueError:
            self._params = before
            raise

    def reset(self) -> None:
        self._state = {}
        if self._user is not None and hasattr(self._user, "reset"):
            self._user.reset()
        else:
            self._user = self._build(self._params)

    def get_state(self) -> dict:
        return dict(self._user.get_state()) if hasattr(self._user, "get_state") else {}

    def set_state(self, state) -> None:
        if hasattr(self._user, "set_state"):
            self._user.set_state(dict(state))
        elif state:
            raise ValueError(f"{self.NAME}: a state {sorted(state)} for a law without set_state")

    def step(self, x, z_ref: float) -> ControlOutput:
        if len(x) != 4:
            raise ValueError(f"x must be [w, q, theta, z], got {len(x)} values")
        w, q, theta, z, z_ref = _as_floats(("w", "q", "theta", "z", "z_ref"), (*x, z_ref))
        try:
            out = self._user.step((w, q, theta, z), z_ref)
        except Exception as exc:   # noqa: BLE001 - the user's code: a refused step, not a crash
            raise ValueError(f"{self.NAME}.step raised {type(exc).__name__}: {exc}") from None
        return as_output(self.NAME, out)


def as_output(name: str, out) -> ControlOutput:
    """A law's answer as a ControlOutput: a number (delta_s) or a (delta_s, sigma, u) triple, finite."""
    values = tuple(out) if isinstance(out, tuple) else (out, 0.0, 0.0)
    try:
        if len(values) != 3:
            raise ValueError
        return ControlOutput(*(_as_float("delta_s", v) for v in values))
    except ValueError:
        raise ValueError(f"{name}.step returned {out!r}: not a finite number or (delta_s, sigma, u)") from None
