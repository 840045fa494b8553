"""Progress of long steps, one way everywhere: a rich bar on a terminal, a plain line otherwise.

* On a terminal: a rich progress bar (done/total, elapsed, time left) or, for a step with no
  known total (a numba compile), a spinner with the elapsed time.
* Not on a terminal (output to a log file, CI, ``CliRunner``): a plain line
  ``label: 300/1500 (20%), elapsed 0:12, ETA 0:48  info`` at most every ``every`` seconds
  (10 s by default, ``CERNET_PROGRESS_EVERY`` overrides), and one closing line when it ends.
* The Python API: ``log_progress(label, total)`` gives a callback that writes the same plain
  lines to ``logging.getLogger("cernet.progress")`` at INFO, which is quiet unless the caller
  configures logging (``logging.basicConfig(level=logging.INFO)``).

    with StepProgress("train", total=1500, console=console) as p:
        p.update(done, info="loss 1.2e-03")
    with heartbeat("doctor: numba compile", console=console):
        compile_it()
"""

from __future__ import annotations

import logging
import os
import threading
import time
from contextlib import contextmanager
from typing import Callable, Iterator

logger = logging.getLogger("cernet.progress")
DEFAULT_EVERY = 10.0


def plain_every() -> float:
    """Seconds between two plain progress lines (``CERNET_PROGRESS_EVERY``, default 10)."""
    try:
        return max(0.0, float(os.environ.get("CERNET_PROGRESS_EVERY", DEFAULT_EVERY)))
    except ValueError:
        return DEFAULT_EVERY


def fmt_time(s: float | None) -> str:
    """0:07, 12:03, 1:02:03; '?' when unknown."""
    if s is None or s != s or s == float("inf"):
        return "?"
    s = int(round(s))
    h, m, sec = s // 3600, s % 3600 // 60, s % 60
    return f"{h}:{m:02d}:{sec:02d}" if h else f"{m}:{sec:02d}"


def progress_line(label: str, done: int, total: int | None, elapsed: float, info: str = "") -> str:
    """``label: done/total (pct), elapsed m:ss, ETA m:ss  info`` (ETA from the mean rate so far)."""
    if total:
        eta = elapsed / done * (total - done) if done > 0 else None
        head = f"{label}: {done:,}/{total:,} ({100 * done / total:.0f}%), elapsed {fmt_time(elapsed)}, ETA {fmt_time(eta)}"
    else:
        head = f"{label}: {done:,} done, elapsed {fmt_time(elapsed)}"
    return head + (f"  {info}" if info else "")


class PlainLines:
    """The periodic plain line: ``update()`` emits at most every ``every`` s; ``close()`` always once."""

    def __init__(
        self,
        label: str,
        total: int | None,
        emit: Callable[[str], None],
        every: float | None = None,
        clock: Callable[[], float] = time.monotonic,
    ):
        self.label, self.total, self.emit, self.clock = label, total, emit, clock
        self.every = plain_every() if every is None else every
        self.t0 = self.last = clock()
        self.done, self.info, self.closed = 0, "", False

    def update(self, done: int | None = None, advance: int = 0, info: str | None = None) -> None:
        self.done = self.done + advance if done is None else done
        if info is not None:
            self.info = info
        now = self.clock()
        if now - self.last >= self.every and (self.total is None or self.done < self.total):
            self.last = now
            self.emit(progress_line(self.label, self.done, self.total, now - self.t0, self.info))

    def close(self) -> None:
        if not self.closed:
            self.closed = True
            el = self.clock() - self.t0
            tail = f"  {self.info}" if self.info else ""
            n = f"{self.done:,}/{self.total:,}" if self.total else f"{self.done:,}"
            self.emit(f"{self.label}: {n} in {fmt_time(el)}{tail}")


def is_terminal(console) -> bool:
    return bool(console is not None and console.is_terminal and not console.is_dumb_terminal)


def _plain_emit(console) -> Callable[[str], None]:
    if console is None:
        return logger.info
    return lambda line: console.print(line, markup=False, highlight=False, soft_wrap=True)


class StepProgress:
    """A bar (terminal) or periodic plain lines (anything else) for one step of known length."""

    def __init__(self, label: str, total: int | None, console=None, every: float | None = None, transient: bool = False):
        self.label, self.total, self.console = label, total, console
        self.bar = None
        if is_terminal(console):
            from rich.markup import escape
            from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

            self.bar = Progress(
                TextColumn(f"[bold]{escape(label)}"),
                BarColumn(bar_width=20),
                MofNCompleteColumn(),
                TimeElapsedColumn(),
                TimeRemainingColumn(),
                TextColumn("{task.fields[info]}"),
                console=console,
                transient=transient,
            )
            self.task = self.bar.add_task(label, total=total, info="")
            self.plain = None
        else:
            self.plain = PlainLines(label, total, _plain_emit(console), every)

    def __enter__(self) -> "StepProgress":
        if self.bar is not None:
            self.bar.start()
        return self

    def __exit__(self, exc_type, *exc) -> None:
        self.close(quiet=exc_type is not None)  # on an error the command prints its one line, no tally

    def update(self, done: int | None = None, advance: int = 0, info: str | None = None) -> None:
        if self.bar is not None:
            from rich.markup import escape

            kw = {"info": escape(info)} if info is not None else {}
            if done is None:
                self.bar.update(self.task, advance=advance, **kw)
            else:
                self.bar.update(self.task, completed=done, **kw)
        else:
            self.plain.update(done, advance, info)

    def print(self, message: str) -> None:
        """A line above the bar (markup allowed), or a plain line (into ``logging`` without a console)."""
        if self.console is not None:
            (self.bar.console if self.bar is not None else self.console).print(message)
        else:
            from rich.text import Text

            logger.info(Text.from_markup(message).plain)

    def close(self, quiet: bool = False) -> None:
        if self.bar is not None:
            self.bar.stop()
        elif self.plain is not None:
            if quiet:
                self.plain.closed = True
            self.plain.close()


@contextmanager
def heartbeat(label: str, console=None, every: float | None = None, start: bool = False) -> Iterator[Callable[[str], None]]:
    """A step of unknown length: a spinner with the elapsed time on a terminal, else a plain line
    ``label: elapsed 0:10`` every ``every`` s from a background thread (``start``: and ``label ...``
    when it starts, for a step that may take seconds).  Yields ``set_label(str)``."""
    state = {"label": label}
    if is_terminal(console):
        from rich.markup import escape

        t0 = time.monotonic()
        with console.status(escape(label)) as st:

            def set_label(s: str) -> None:
                state["label"] = s
                st.update(f"{escape(s)}  [dim]{fmt_time(time.monotonic() - t0)}[/]")

            yield set_label
        return
    emit, gap = _plain_emit(console), plain_every() if every is None else every
    stop, t0 = threading.Event(), time.monotonic()
    if start:
        emit(f"{label} ...")

    def beat() -> None:
        while not stop.wait(max(gap, 0.05)):
            emit(f"{state['label']}: still running, elapsed {fmt_time(time.monotonic() - t0)}")

    th = threading.Thread(target=beat, daemon=True)
    th.start()
    try:
        yield lambda s: state.update(label=s)
    finally:
        stop.set()
        th.join(timeout=1.0)


def log_progress(label: str, total: int | None, every: float | None = None) -> PlainLines:
    """Plain progress lines into ``logging`` (logger ``cernet.progress``, INFO): for API callers."""
    return PlainLines(label, total, logger.info, every)


def train_callback(p: StepProgress | PlainLines, every_epochs: int = 10) -> Callable:
    """Adapt a progress object to ``train(progress=...)``'s ``(done, loss, best)`` signature."""

    def cb(done, loss, best) -> None:
        total = getattr(p, "total", None)
        if done % every_epochs == 0 or done == total:
            p.update(done, info=f"loss {float(loss.mean()):.2e} best {float(best.min()):.2e}")

    return cb


class Reporter:
    """Where a long API function reports: a console (the CLI) or ``logging`` (the API's default).

    ``steps(label, total)`` -> a ``StepProgress`` (use as a context manager, ``.update(...)``);
    ``busy(label)`` -> ``heartbeat`` for a step of unknown length; ``log(message)`` -> one line.
    """

    def __init__(self, console=None, every: float | None = None):
        self.console, self.every = console, every

    def steps(self, label: str, total: int | None, transient: bool = False) -> StepProgress:
        return StepProgress(label, total, self.console, self.every, transient=transient)

    def busy(self, label: str, start: bool = False):
        return heartbeat(label, self.console, self.every, start)

    def log(self, message: str) -> None:
        if self.console is not None:
            self.console.print(message)
        else:
            from rich.text import Text

            logger.info(Text.from_markup(message).plain)
