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
    value: str                      # "module:Class"
    dist: str | None
    _ep: Any = field(repr=False, default=None)

    def load(self) -> type[Backend]:
        try:
            cls = self._ep.load()
        except ImportError as e:
            what = f"the distribution {self.dist!r}" if self.dist else "the package that provides it"
            raise BackendError(f"backend {self.name!r} could not be imported ({e}); reinstall {what}") from None
        if not (isinstance(cls, type) and issubclass(cls, Backend)):
            raise BackendError(f"entry point {self.name!r} = {self.value} is not a cernet Backend class")
        return cls


def install_hint(name: str) -> str:
    """How to install what backend ``name`` needs: the backend class says (``Backend.install_hint``)."""
    entry = discover().get(name)
    if entry is None:
        return "install the package that provides it"
    try:
        return entry.load().install_hint()
    except BackendError as e:
        return str(e)


def discover() -> dict[str, BackendEntry]:
    """Every backend registered under ``cernet.backends`` (nothing is imported)."""
    found: dict[str, BackendEntry] = {}
    for ep in entry_points(group=GROUP):
        dist = getattr(getattr(ep, "dist", None), "name", None)
        found.setdefault(ep.name, BackendEntry(ep.name, ep.value, dist, ep))
    return dict(sorted(found.items()))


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
