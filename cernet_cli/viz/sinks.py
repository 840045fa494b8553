"""Where a Rerun stream goes: ``--rerun off|save:PATH|spawn|connect[:URL]|serve[:PORT]``."""

from __future__ import annotations

import os
import socket
import sys
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import urlparse

APP_ID = "cernet"


DEFAULT_CONNECT_URL = "rerun+http://127.0.0.1:9876/proxy"


DEFAULT_SERVE_PORT = 9876


SERVE_MEMORY_LIMIT = "512MiB"


SINK_HELP = "off | save:PATH.rrd | spawn | connect[:URL] | serve[:PORT] (this machine only) | serve:HOST:PORT"


class VizError(ValueError):
    """A --rerun value that cannot work here (bad spec, no display, no viewer listening)."""


_LATE: list[str] = []


def late_error(message: str) -> None:
    """A sink that failed while closing (a full disk under --rerun save): said once the command
    has kept its results (``cli.common.friendly_errors`` prints it and exits 2), never a traceback."""
    _LATE.append(message)


def take_late_errors() -> list[str]:
    out = list(_LATE)
    _LATE.clear()
    return out


# --- sink specs -----------------------------------------------------------------------------
@dataclass(frozen=True)
class Sink:
    kind: str  # off | save | spawn | connect | serve
    target: str | None = None  # path, URL or port

    def __str__(self) -> str:
        return self.kind if self.target is None else f"{self.kind}:{self.target}"


def parse_sink(spec: "str | Sink | None") -> Sink:
    """``off``, ``save:PATH``, ``spawn``, ``connect[:URL]``, ``serve[:PORT]`` -> a Sink."""
    if isinstance(spec, Sink):
        return spec
    s = "" if spec is None else str(spec).strip()
    kind, _, arg = s.partition(":")
    kind, arg = kind.lower(), arg.strip()
    if kind in ("", "off", "none", "no", "false"):
        return Sink("off")
    if kind == "save":
        if not arg:
            raise VizError("--rerun save needs a file: save:runs/session.rrd")
        return Sink("save", arg)
    if kind == "spawn":
        if arg:
            raise VizError("--rerun spawn takes no argument")
        return Sink("spawn")
    if kind == "connect":
        url = arg or DEFAULT_CONNECT_URL
        if "://" not in url:  # connect:HOST:PORT
            url = f"rerun+http://{url}/proxy"
        return Sink("connect", url)
    if kind == "serve":
        host, _, port = arg.rpartition(":")
        if port and not (port.isdigit() and 0 < int(port) < 65536):
            raise VizError(f"--rerun serve:{arg}: the port must be a number 1-65535")
        if host:
            _check_host(host, arg)
        port = port or str(DEFAULT_SERVE_PORT)
        return Sink("serve", f"{host}:{port}" if host else port)
    raise VizError(f"--rerun {s!r}: use one of {SINK_HELP}")


SERVE_HOST = "127.0.0.1"  # --rerun serve listens on this machine only, unless a host is named


def _check_host(host: str, arg: str) -> None:
    import ipaddress

    try:
        ipaddress.ip_address(host.strip("[]"))
    except ValueError:
        if host != "localhost":
            raise VizError(
                f"--rerun serve:{arg}: {host!r} is not an IP address to listen on (serve:PORT listens "
                f"on this machine only; serve:0.0.0.0:PORT on every network interface)"
            ) from None


def serve_address(sink: Sink) -> tuple[str, int]:
    """(host, port) a ``serve`` sink listens on: loopback unless the spec named a host."""
    host, _, port = str(sink.target).rpartition(":")
    return (host.strip("[]") or SERVE_HOST), int(port)


def check_port_free(host: str, port: int, what: str) -> None:
    """Refuse up front a port another server listens on (the Rerun server would fail later, in
    its own thread, after the run had started; `cernet sim serve` uses it too)."""
    fam = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(fam, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((host, port))
        except OSError as e:
            raise VizError(
                f"{what}: cannot listen on {host}:{port} ({e.strerror or e}: is another server on "
                f"that port?); choose another port"
            ) from None


def has_display() -> bool:
    """Whether a native viewer window could open here (what ``rr.spawn()`` needs)."""
    if sys.platform.startswith("linux"):
        return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
    return True  # macOS / Windows always have a desktop session


def analytics_config() -> Path | None:
    """Where Rerun keeps its analytics setting (what ``rerun analytics config`` names): the
    platform's config folder, then ``rerun/analytics.json``; None where cernet does not know it."""
    if sys.platform == "darwin":
        return Path.home() / "Library" / "Application Support" / "rerun" / "analytics.json"
    if sys.platform.startswith("win"):
        return None
    xdg = os.environ.get("XDG_CONFIG_HOME", "")
    base = Path(xdg) if xdg and Path(xdg).is_absolute() else Path.home() / ".config"
    return base / "rerun" / "analytics.json"


def analytics_off() -> bool:
    """Rerun's analytics is off unless the user turned it on.  The Rerun viewer (the ``rerun``
    program: ``--rerun spawn`` starts it, ``rerun FILE.rrd`` opens a recording) sends anonymous
    usage data to the Rerun team, and its first run writes a config that enables it.  Before a
    Rerun stream starts, a machine with no such config yet gets one that disables it, from
    Rerun's own ``rerun analytics disable`` (run with ``CI`` set, which keeps that command from
    recording anything itself).  A config that exists is the user's choice (``rerun analytics
    enable`` or ``disable``) and is left as it is.  True when a config was written
    (docs/rerun.md)."""
    import subprocess

    path = analytics_config()
    if path is None or os.path.lexists(path):
        return False
    try:
        subprocess.run(
            [sys.executable, "-m", "rerun_cli", "analytics", "disable"],
            env={**os.environ, "CI": "true"},
            stdin=subprocess.DEVNULL,
            capture_output=True,
            timeout=60,
            check=False,
        )
    except (OSError, subprocess.SubprocessError):
        return False
    return path.exists()


def _listening(url: str, timeout: float = 0.5) -> bool:
    u = urlparse(url)
    host, port = u.hostname or "127.0.0.1", u.port or 9876
    try:
        with socket.create_connection((host, port), timeout=timeout):
            return True
    except OSError:
        return False
