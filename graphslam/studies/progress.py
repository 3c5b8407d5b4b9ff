"""What a long run shows while it works: progress on stderr, and warnings that name the method.

On a terminal each stage (simulate, a method's pings, its chart, the
figures, a study's runs) gets a tqdm bar; anywhere else (a log file, a CI
job, ``nohup``) a bar would be thousands of carriage returns or nothing, so
the same stage writes one plain line a minute instead::

    isam2: ping 1200/4800, 25 %, 3.1 min elapsed, ~9 min left

and one closing line if it ran that long. Stages whose work gives no
per-item callback (the batch solve, a chart) are "elapsed only": a
heartbeat thread keeps their bar or their minute lines going.

Warnings logged while a method runs are prefixed with its name
(``isam2: huber_downweighted: ...``), and the fault warnings that every
estimator's own screening of the same log would repeat are printed once,
by the screening :func:`graphslam.studies.run.run_methods` does first.

Only presentation lives here: nothing is computed, and the library below
never prints (it logs, and calls ``progress(n)`` where it offers one).
"""

from __future__ import annotations

import contextlib
import contextvars
import logging
import math
import sys
import threading
import time
from collections.abc import Callable, Iterator

#: Seconds between two plain progress lines when stderr is not a terminal.
LINE_INTERVAL_S = 60.0
#: Seconds between two refreshes of an elapsed-only bar on a terminal.
TICK_S = 1.0


def _duration(seconds: float) -> str:
    """'42 s', '3.1 min', '2.0 h'."""
    if seconds < 60.0:
        return f"{seconds:.0f} s"
    if seconds < 3600.0:
        return f"{seconds / 60.0:.1f} min"
    return f"{seconds / 3600.0:.1f} h"


def _left(seconds: float) -> str:
    if seconds < 60.0:
        return f"~{seconds:.0f} s left"
    if seconds < 3600.0:
        return f"~{seconds / 60.0:.0f} min left"
    return f"~{seconds / 3600.0:.1f} h left"


class LineProgress:
    """Progress as one plain line every ``interval_s`` (for a stderr that is not a terminal).

    The tqdm-like calls ``update(n)``, ``refresh()`` and ``close()``. With a
    ``total`` a line reads ``"<desc>: <unit> i/total, p %, t elapsed, ~r left"``;
    without one, ``"<desc>: t elapsed"``. ``close()`` writes a last line
    (``"<desc>: done, N <unit>s in t"``) only if the stage ran at least one
    interval, so short stages stay silent.

    Parameters
    ----------
    total : int or None
    description : str
    unit : str, default "ping"
    stream : text file, default sys.stderr
    clock : callable, default time.monotonic
        Seconds; injected by tests.
    interval_s : float, default :data:`LINE_INTERVAL_S`

    Examples
    --------
    >>> import io
    >>> now = [0.0]
    >>> out = io.StringIO()
    >>> bar = LineProgress(4800, "isam2", stream=out, clock=lambda: now[0])
    >>> now[0] = 186.0; bar.update(1200)
    >>> print(out.getvalue(), end="")
    isam2: ping 1200/4800, 25 %, 3.1 min elapsed, ~9 min left
    """

    def __init__(
        self,
        total: int | None,
        description: str,
        *,
        unit: str = "ping",
        stream=None,
        clock: Callable[[], float] = time.monotonic,
        interval_s: float = LINE_INTERVAL_S,
    ) -> None:
        self.total = total
        self.description = description
        self.unit = unit
        self.n = 0
        self._stream = stream
        self._clock = clock
        self._interval_s = float(interval_s)
        self._start = clock()
        self._last = self._start
        self._lock = threading.Lock()
        self._closed = False

    def _write(self, text: str) -> None:
        stream = self._stream if self._stream is not None else sys.stderr
        print(text, file=stream, flush=True)

    def line(self, now: float | None = None) -> str:
        """The progress line as of ``now`` (default: the clock)."""
        elapsed = (self._clock() if now is None else now) - self._start
        head = f"{self.description}: "
        if not self.total:
            return head + f"{_duration(elapsed)} elapsed"
        done = min(self.n, self.total)
        percent = math.floor(100.0 * done / self.total)
        text = head + f"{self.unit} {done}/{self.total}, {percent} %, {_duration(elapsed)} elapsed"
        if 0 < done < self.total:
            text += ", " + _left(elapsed * (self.total - done) / done)
        return text

    def _maybe_write(self) -> None:
        now = self._clock()
        if now - self._last >= self._interval_s:
            self._last = now
            self._write(self.line(now))

    def update(self, n: int = 1) -> None:
        with self._lock:
            self.n += n
            self._maybe_write()

    def refresh(self) -> None:
        """Write a line if an interval has passed (the heartbeat of elapsed-only stages)."""
        with self._lock:
            if not self._closed:
                self._maybe_write()

    def close(self) -> None:
        with self._lock:
            if self._closed:
                return
            self._closed = True
            elapsed = self._clock() - self._start
            if elapsed >= self._interval_s:
                count = f", {self.n} {self.unit}s" if self.total else ""
                self._write(f"{self.description}: done{count} in {_duration(elapsed)}")


def progress_factory(
    *,
    stream=None,
    clock: Callable[[], float] = time.monotonic,
    interval_s: float = LINE_INTERVAL_S,
    terminal: bool | None = None,
) -> Callable:
    """A ``factory(total, description, unit="ping")`` of progress objects for ``stream``.

    A tqdm bar when ``stream`` (default stderr) is a terminal, otherwise a
    :class:`LineProgress`. ``terminal`` forces either. ``total=None`` makes
    an elapsed-only bar.
    """

    def make(total: int | None, description: str, unit: str = "ping"):
        out = stream if stream is not None else sys.stderr
        tty = terminal if terminal is not None else bool(getattr(out, "isatty", lambda: False)())
        if tty:
            from tqdm import tqdm

            return tqdm(total=total, desc=description, unit=unit, leave=False, file=out)
        return LineProgress(
            total, description, unit=unit, stream=out, clock=clock, interval_s=interval_s
        )

    return make


@contextlib.contextmanager
def stage(factory: Callable | None, description: str, total: int | None = None,
          unit: str = "ping") -> Iterator[object | None]:
    """A progress bar for the duration of a block, kept alive by a heartbeat thread.

    Yields the bar (``None`` without a factory). The heartbeat calls its
    ``refresh()`` every :data:`TICK_S` so that an elapsed-only bar moves and
    a :class:`LineProgress` writes its minute lines while the block runs
    without calling back (the batch solve, a chart).
    """
    if factory is None:
        yield None
        return
    bar = factory(total, description, unit)
    done = threading.Event()

    def beat() -> None:
        while not done.wait(TICK_S):
            with contextlib.suppress(Exception):  # a closed terminal must not kill the run
                bar.refresh()

    thread = threading.Thread(target=beat, name=f"progress-{description}", daemon=True)
    thread.start()
    try:
        yield bar
    finally:
        done.set()
        thread.join()
        bar.close()


# -- warnings that name the method --------------------------------------------------

_METHOD: contextvars.ContextVar[str | None] = contextvars.ContextVar("method", default=None)
_SCREENING_LOGGER = "graphslam.backend.screening"


class _MethodFilter(logging.Filter):
    """Prefix WARNING and worse records with the running method; drop repeated screening lines."""

    def __init__(self, name: str, seen: set[str] | None, drop_seen: bool) -> None:
        super().__init__()
        self.method = name
        self.seen = seen
        self.drop_seen = drop_seen

    def filter(self, record: logging.LogRecord) -> bool:
        if _METHOD.get() != self.method or record.levelno < logging.WARNING:
            return True
        if getattr(record, "graphslam_method", None) is None:
            text = record.getMessage()
            if self.seen is not None and record.name == _SCREENING_LOGGER:
                if self.drop_seen and text in self.seen:
                    record.graphslam_method = ""  # decided: dropped for every handler
                    return False
                if not self.drop_seen:
                    self.seen.add(text)
            record.msg, record.args = f"{self.method}: {text}", None
            record.graphslam_method = self.method
        return record.graphslam_method != ""


@contextlib.contextmanager
def method_warnings(name: str, *, seen: set[str] | None = None,
                    record_seen: bool = False) -> Iterator[None]:
    """While the block runs, warnings on any handler of the root logger read ``"<name>: ..."``.

    Parameters
    ----------
    name : str
        What to name (a method, or e.g. "mission log").
    seen : set of str, optional
        Screening warnings (:mod:`graphslam.backend.screening`) already
        printed. With ``record_seen`` their text is added to it; without,
        those repeated inside the block are dropped: every estimator screens
        the same log and would print the same faults again.

    The filter goes on the root logger's handlers (and on
    :data:`logging.lastResort`, which prints when there are none, as in a
    study's worker processes) for the block only.
    """
    flt = _MethodFilter(name, seen, drop_seen=not record_seen)
    handlers = [*logging.getLogger().handlers]
    if logging.lastResort is not None:
        handlers.append(logging.lastResort)
    token = _METHOD.set(name)
    for handler in handlers:
        handler.addFilter(flt)
    try:
        yield
    finally:
        for handler in handlers:
            handler.removeFilter(flt)
        _METHOD.reset(token)
