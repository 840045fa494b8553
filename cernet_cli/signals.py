"""SIGTERM and SIGHUP take the same path as Ctrl-C: one place for every command.

``handle_stops()`` (entered by every command through ``cli.common.friendly_errors``) makes SIGTERM
and SIGHUP raise :class:`Stopped`, a ``KeyboardInterrupt``, in the main thread.  Every loop that
already stops cleanly on Ctrl-C (train keeps its best-so-far, record and generate keep the
finished letters, ``robot.loop.session`` closes the backend: torque released or held as
configured) therefore stops as cleanly on a ``kill`` or a closed terminal.  ``exit_code()`` is
the shell's convention: 128 + the signal (130 Ctrl-C, 143 SIGTERM, 129 SIGHUP).

``deferred()`` holds stops back while it runs (closing a backend, writing the final
checkpoint): a second signal there is remembered and raised when it ends, so it cannot cut
the safe stop short.  Once a stop has been raised, every later one is held the same way: the
command is already stopping cleanly (saving the finished letters, the --json summary, the
figure), and a second Ctrl-C or SIGTERM a moment later must not cut that short; the exit code
still says it (``pending``).  SIGKILL cannot be caught: it loses at most the current letter or
checkpoint interval (every finished letter and periodic checkpoint is already on disk).

``run_process(app)`` (the ``cernet`` entry point, ``cli.main``) covers the rest of the process's
life, before a command begins and after it ends (the interpreter's own shutdown takes a second or
more with torch loaded): a stop there never kills it with the default handler (rc -15 / -1).
Before the command: it stops at once, exit 128 + the signal.  After it: the command's files are
written and its exit code is decided, so the process exits at once with that code (a command that
succeeded: 128 + the signal).
"""

from __future__ import annotations

import os
import signal
import sys
import threading
from contextlib import contextmanager
from typing import NoReturn

CAUGHT = tuple(s for s in (getattr(signal, "SIGTERM", None), getattr(signal, "SIGHUP", None)) if s is not None)

_state: dict[str, int | None] = {"signal": None, "pending": None}
_depth = [0]  # how many deferred() blocks are open
# run_process: whether it is on, how many handle_stops() are open, the code of the command that
# ended (None while none has), a stop that came before the command began
_proc: dict = {"on": False, "open": 0, "code": None, "early": None}


class Stopped(KeyboardInterrupt):
    """The process was asked to stop (SIGTERM, SIGHUP): handled exactly like Ctrl-C."""

    def __init__(self, signum: int):
        super().__init__(f"stopped by {signal.Signals(signum).name}")
        self.signum = signum


def _hold(signum) -> bool:
    """Remember ``signum``; True when it is to be held (a safe stop runs, or one is under way)."""
    stopping = _state["signal"] is not None
    _state["signal"] = signum
    if _depth[0] or stopping:
        _state["pending"] = signum
        return True
    return False


def _handler(signum, frame):
    if not _hold(signum):
        raise Stopped(signum)


def _sigint(signum, frame):
    if not _hold(signum):
        raise KeyboardInterrupt


@contextmanager
def handle_stops():
    """SIGTERM/SIGHUP (and SIGINT, for ``deferred``) -> KeyboardInterrupt while this runs (a
    nested one: the outer one's)."""
    if threading.current_thread() is not threading.main_thread() or _proc["open"]:
        yield
        return
    _state.update(signal=None, pending=None)
    _depth[0] = 0
    old = {}
    for s in (*CAUGHT, signal.SIGINT):
        try:
            prev = signal.getsignal(s)
            if s == signal.SIGINT and prev not in (signal.default_int_handler, _outside):
                continue  # someone else handles Ctrl-C (a test runner): leave it
            old[s] = prev
            signal.signal(s, _sigint if s == signal.SIGINT else _handler)
        except (ValueError, OSError):  # not the main interpreter / unsupported
            pass
    _proc["open"] += 1
    code = 1
    try:
        yield
        code = 0
    except BaseException as e:
        code = _code_of(e)
        raise
    finally:
        _proc["open"] -= 1
        if _proc["on"]:  # the command is over: a later stop exits with its code (run_process)
            _proc["code"] = code or (exit_code() if _state["signal"] is not None else 0)
        for s, h in old.items():
            signal.signal(s, h)


def _code_of(e: BaseException) -> int:
    """The exit code an exception leaving a command stands for."""
    if isinstance(e, KeyboardInterrupt):
        return exit_code(e)
    code = getattr(e, "exit_code", None)  # click's / typer's Exit
    if code is None and isinstance(e, SystemExit):
        code = 0 if e.code is None else e.code if isinstance(e.code, int) else 1
    return code if isinstance(code, int) else 1


def _outside(signum, frame):
    """A stop while no command runs in a ``run_process`` process."""
    if _proc["code"] is not None:  # after the command: its files are written, its code decided
        _flush()
        os._exit(_proc["code"] or 128 + signum)
    _proc["early"] = _proc["early"] or signum
    if signum == signal.SIGINT:
        raise KeyboardInterrupt
    raise Stopped(signum)


def _flush() -> None:
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except Exception:  # a closed pipe: nothing more can be said
            pass


def run_process(main) -> NoReturn:
    """Run ``main()`` (the CLI) as the whole process: SIGTERM, SIGHUP and Ctrl-C are handled from
    before the command begins until the process exits (module docstring); then the process ends."""
    _proc.update(on=True, open=0, code=None, early=None)
    for s in (*CAUGHT, signal.SIGINT):
        try:
            signal.signal(s, _outside)
        except (ValueError, OSError):
            pass
    code: int | str | None = 0
    try:
        main()
    except SystemExit as e:
        code = e.code
    except KeyboardInterrupt as e:  # a stop before the command caught it
        code = exit_code(e) if isinstance(e, Stopped) else 130
    if _proc["code"] is None and _proc["early"] is not None:  # stopped before the command began
        code = 128 + int(_proc["early"])
    if isinstance(code, str):  # sys.exit("message")
        print(code, file=sys.stderr)
    _proc["code"] = code = code if isinstance(code, int) else 0 if code is None else 1
    # The interpreter's own shutdown (its modules torn down: a second or more with torch loaded)
    # runs with signals back at their default handlers, so a SIGTERM or SIGHUP there would kill
    # the process (rc -15 / -1).  What a normal exit does before it is done here instead (the
    # non-daemon threads joined, the atexit functions, the output flushed), then the process ends.
    for t in threading.enumerate():
        if t is not threading.main_thread() and not t.daemon:
            t.join()
    import atexit

    atexit._run_exitfuncs()
    _flush()
    os._exit(code)


@contextmanager
def deferred(raise_after: bool = True):
    """Hold stops back while the body runs (a safe stop must not be cut short); then raise the
    held one (``raise_after``), or leave it pending for ``pending()`` (the command's exit code)."""
    _depth[0] += 1
    try:
        yield
    finally:
        _depth[0] -= 1
        held = _state["pending"]
        if raise_after and not _depth[0] and held is not None:
            _state["pending"] = None
            if held == signal.SIGINT:
                raise KeyboardInterrupt
            raise Stopped(held)


def hold(exc: KeyboardInterrupt) -> None:
    """A stop ``exc`` raised once the work it would cut short was done (closing a viewer after the
    last letter): held for the exit code (``pending``), as ``deferred(raise_after=False)`` does, so
    the command still writes its files and summary."""
    signum = exc.signum if isinstance(exc, Stopped) else signal.SIGINT
    _state["pending"] = signum
    if _state["signal"] is None:
        _state["signal"] = signum


def pending() -> int | None:
    """A stop held back by ``deferred(raise_after=False)`` and not raised yet."""
    return _state["pending"]


def exit_code(exc: BaseException | None = None) -> int:
    """128 + the signal that stopped the run: 130 for Ctrl-C, 143 SIGTERM, 129 SIGHUP."""
    if isinstance(exc, Stopped):
        return 128 + exc.signum
    s = _state["signal"]
    return 128 + int(s) if s is not None else 130


def received() -> int | None:
    """The last stop signal received in this command, if any."""
    return _state["signal"]
