"""How backends are found: the entry-point group ``cernet.backends`` (built-in ones register
through it too), option parsing for ``--backend-opt``, and instantiation by name.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from importlib.metadata import entry_points
from typing import Any

from cernet_cli.robot.backend import Backend, BackendError

GROUP = "cernet.backends"


# --- discovery -----------------------------------------------------------------------------
@dataclass
class BackendEntry:
    name: str
    value: str  # "module:Class"
    dist: str | None
    _ep: Any = field(repr=False, default=None)
    shadowed: list[str] = field(default_factory=list)  # other entries of the same name, ignored

    def load(self) -> type[Backend]:
        """The backend class; a plugin that fails to import (it raises, has a SyntaxError, calls
        sys.exit, raises KeyboardInterrupt itself) is a BackendError naming it, so it never takes the
        command or the others down."""
        try:
            cls = self._ep.load()
        except ImportError as e:
            what = f"the distribution {self.dist!r}" if self.dist else "the package that provides it"
            raise BackendError(f"backend {self.name!r} could not be imported ({e}); reinstall {what}") from None
        except (Exception, SystemExit, KeyboardInterrupt) as e:  # noqa: BLE001 -- a broken plugin, said in one line
            if plugin_error(e) is None:  # a real Ctrl-C or stop signal while importing: the command stops
                raise
            why = f"called sys.exit({e.code!r})" if isinstance(e, SystemExit) else plugin_error(e)
            raise BackendError(
                f"backend {self.name!r} ({self.value}, from {self.dist or 'an unknown package'}) is "
                f"broken: importing it {'' if isinstance(e, SystemExit) else 'raised '}{why}"
            ) from None
        if not (isinstance(cls, type) and issubclass(cls, Backend)):
            raise BackendError(f"entry point {self.name!r} = {self.value} is not a cernet Backend class")
        return cls


def plugin_error(e: BaseException) -> str | None:
    """What a plugin's failure ``e`` says in one line, or None when ``e`` is a stop the command
    must go on with: a Ctrl-C or stop signal that really arrived (``cernet_cli.signals`` saw it),
    not a KeyboardInterrupt the plugin's own code raised."""
    from cernet_cli import signals

    if isinstance(e, BackendError):
        return str(e)
    if isinstance(e, SystemExit):
        return f"called sys.exit({e.code!r})"
    if isinstance(e, KeyboardInterrupt):
        if isinstance(e, signals.Stopped) or signals.received() is not None:
            return None
        return f"KeyboardInterrupt{f': {e}' if str(e) else ''} (its own code raised it; no Ctrl-C came)"
    if isinstance(e, Exception):
        return f"{type(e).__name__}: {e}"
    return None


def install_hint(name: str) -> str:
    """How to install what backend ``name`` needs: the backend class says (``Backend.install_hint``)."""
    entry = discover().get(name)
    if entry is None:
        return "install the package that provides it"
    try:
        return entry.load().install_hint()
    except BackendError as e:
        return str(e)


BUILTIN_DIST = "cernet"
_warned: set[tuple[str, str]] = set()


def is_builtin(entry: BackendEntry) -> bool:
    """Registered by cernet itself (its own distribution's entry points)."""
    return entry.dist == BUILTIN_DIST if entry.dist else entry.value.startswith("cernet_backends.")


def discover() -> dict[str, BackendEntry]:
    """Every backend registered under ``cernet.backends`` (nothing is imported).  A plugin that
    registers the name of a built-in backend (``sim``, ...) does not replace it: the built-in
    wins, and the clash is said once on stderr and kept in ``entry.shadowed``."""
    found: dict[str, BackendEntry] = {}
    for ep in entry_points(group=GROUP):
        dist = getattr(getattr(ep, "dist", None), "name", None)
        new = BackendEntry(ep.name, ep.value, dist, ep)
        old = found.get(ep.name)
        if old is None:
            found[ep.name] = new
            continue
        if old.value == new.value and old.dist == new.dist:
            continue  # the same entry seen twice (two paths)
        keep, drop = (new, old) if is_builtin(new) and not is_builtin(old) else (old, new)
        keep.shadowed = [*old.shadowed, *new.shadowed, f"{drop.value} (from {drop.dist or 'an unknown package'})"]
        found[ep.name] = keep
        _warn_clash(keep, drop)
    return dict(sorted(found.items()))


def _warn_clash(keep: BackendEntry, drop: BackendEntry) -> None:
    import sys

    key = (drop.name, drop.value)
    if key in _warned:
        return
    _warned.add(key)
    why = "the built-in one is used" if is_builtin(keep) else f"{keep.value} is used"
    print(
        f"warning: backend name {drop.name!r} is registered twice: {drop.value} (from "
        f"{drop.dist or 'an unknown package'}) is ignored, {why}",
        file=sys.stderr,
    )


def parse_options(pairs: list[str] | None) -> dict[str, Any]:
    """``key=value`` strings -> dict, values parsed as bool/int/float/str."""
    opts: dict[str, Any] = {}
    for p in pairs or []:
        if "=" not in p:
            raise BackendError(f"backend option {p!r} must look like key=value")
        k, v = p.split("=", 1)
        opts[k.strip().replace("-", "_")] = _parse_value(v.strip())
    return opts


def _parse_value(v: str):
    if v.lower() in ("true", "yes", "on"):
        return True
    if v.lower() in ("false", "no", "off"):
        return False
    for t in (int, float):
        try:
            return t(v)
        except ValueError:
            pass
    return v


def get_backend_class(name: str) -> type[Backend]:
    entries = discover()
    if name not in entries:
        have = ", ".join(entries) or "none"
        raise BackendError(f"unknown backend {name!r}; installed backends: {have} (see `cernet backends`)")
    cls = entries[name].load()
    miss = cls.missing()
    if miss:
        hint = cls.install_hint()
        raise BackendError(f"backend {name!r} needs {', '.join(miss)}, which is not installed; {hint}")
    return cls


def make_backend(name: str, opts: dict[str, Any] | None = None) -> Backend:
    """Instantiate (not connect) the backend ``name`` with options."""
    return get_backend_class(name)(**(opts or {}))
