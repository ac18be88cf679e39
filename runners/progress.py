"""Progress of a long command: a rich progress bar on a terminal, a plain line every
``every_s`` seconds otherwise (logs, CI, ``nohup``), so that no long run is silent: a
heartbeat thread prints the line even while one item takes longer than that.

    with progress("mugen-eval", total=5000, unit="steps") as advance:
        advance(10, "walk_fwd_0.6")   # 10 more done, now on that item

rich is imported only on a terminal (it is not part of the deploy-only install).
"""

from __future__ import annotations

import contextlib
import sys
import threading
import time
from collections.abc import Callable, Iterator


class PlainProgress:
    """``<prog>: <done>/<total> <unit> (<pct>%) <item>, <elapsed> s, eta <s> s`` every `every_s`."""

    def __init__(self, prog: str, total: int, unit: str, every_s: float, stream, clock=time.monotonic):
        self.prog, self.total, self.unit = prog, total, unit
        self.every_s, self.stream, self.clock = every_s, stream, clock
        self.done, self.start = 0, clock()
        self.last = self.start

        self.item: str | None = None
        self._finished = False  # the 100% line was printed
        self._lock = threading.Lock()

    def __call__(self, n: int = 1, item: str | None = None) -> None:
        with self._lock:
            self.done += n
            self.item = item if item is not None else self.item
            now = self.clock()
            finished = self.done >= self.total and not self._finished
            if now - self.last >= self.every_s or finished:
                self._finished |= finished
                self._print(now)

    def beat(self) -> None:
        """The line again if none was printed for `every_s` (from the heartbeat thread)."""
        with self._lock:
            now = self.clock()
            if now - self.last >= self.every_s:
                self._print(now)

    def _print(self, now: float) -> None:
        self.last = now
        elapsed = now - self.start
        eta = f"{elapsed / self.done * (self.total - self.done):.0f} s" if self.done else "?"
        pct = 100.0 * self.done / self.total if self.total else 100.0
        where = f" {self.item}" if self.item else ""
        print(f"{self.prog}: {self.done}/{self.total} {self.unit} ({pct:.0f}%){where}, {elapsed:.0f} s, eta {eta}",
              file=self.stream, flush=True)


@contextlib.contextmanager
def progress(prog: str, total: int, unit: str = "steps", every_s: float = 30.0, stream=None,
             terminal: bool | None = None) -> Iterator[Callable[..., None]]:
    """A callable ``advance(n=1, item=None)`` for the block (see the module docstring)."""
    stream = sys.stderr if stream is None else stream
    if terminal is None:
        terminal = hasattr(stream, "isatty") and stream.isatty()
    if not terminal:
        plain = PlainProgress(prog, total, unit, every_s, stream)
        stop = threading.Event()

        def heartbeat():
            while not stop.wait(every_s / 2):
                plain.beat()

        thread = threading.Thread(target=heartbeat, daemon=True)
        thread.start()
        try:
            yield plain
        finally:
            stop.set()
            thread.join()
        return
    from rich.console import Console

    bar = rich_progress("{task.description}", unit, console=Console(file=stream), transient=True)
    with bar:
        task = bar.add_task(prog, total=total)

        def advance(n: int = 1, item: str | None = None) -> None:
            bar.update(task, advance=n, description=f"{prog} {item}" if item else prog)

        yield advance


def rich_progress(description: str, middle: str, **kwargs):
    """A rich `Progress` with the columns both bars use: description, bar, n / total, `middle`
    text, elapsed and remaining time."""
    from rich import progress as rp

    return rp.Progress(rp.TextColumn(description), rp.BarColumn(), rp.MofNCompleteColumn(), rp.TextColumn(middle),
                       rp.TimeElapsedColumn(), rp.TimeRemainingColumn(), **kwargs)
