"""Local worker processes of a study that end with it, however it ends.

A study maps its runs over joblib's loky workers (one process per core,
each holding a few hundred MB of simulated mission and solver). Loky keeps
a worker alive until its current job ends, and then for minutes of idle
time; a study killed while its workers are busy would leave them running as
orphans. Two guards here:

- :func:`watch_parent`, run in every worker as it starts (loky's
  initializer): a daemon thread that ends the worker when its parent process
  is gone (``os.getppid()`` changes: the orphan was handed to another
  parent), polled every :data:`PARENT_POLL_S`. It covers ``kill -9`` of the
  study, which no handler can see.
- :func:`ending_on_signals` around the study's loop in the parent: SIGTERM
  (and SIGHUP) raise :class:`Terminated` like Ctrl-C raises
  ``KeyboardInterrupt``, and on any exception the workers are killed at once
  (:func:`stop_workers`) before it propagates.

Linux's ``prctl(PR_SET_PDEATHSIG)`` was not used: it fires when the parent
*thread* that spawned the worker ends, and loky spawns replacement workers
from a manager thread.
"""

from __future__ import annotations

import contextlib
import logging
import os
import signal
import threading
import time
from collections.abc import Callable, Iterable, Iterator

log_ = logging.getLogger(__name__)

#: Seconds between two checks of a worker's parent.
PARENT_POLL_S = 0.5


class Terminated(KeyboardInterrupt):
    """The study received SIGTERM or SIGHUP (``signal`` holds which).

    A ``KeyboardInterrupt``, like Ctrl-C: no ``except Exception`` (a failed run
    is recorded and the study goes on) may swallow it.
    """

    def __init__(self, signum: int) -> None:
        super().__init__(f"terminated by {signal.Signals(signum).name}")
        self.signal = signum


def watch_parent(parent_pid: int, poll_s: float = PARENT_POLL_S) -> None:
    """Start a daemon thread that ends this process once ``parent_pid`` is no longer its parent.

    ``os._exit``: no clean-up is owed to anyone (the results have no reader),
    and a normal exit could wait on the busy main thread.
    """

    def watch() -> None:
        while True:
            if os.getppid() != parent_pid:
                os._exit(1)
            time.sleep(poll_s)

    thread = threading.Thread(target=watch, name="graphslam-parent-watch", daemon=True)
    thread.start()


def stop_workers() -> None:
    """Kill loky's reusable workers of this process now (no-op if it has none)."""
    with contextlib.suppress(Exception):
        from joblib.externals.loky import reusable_executor

        executor = reusable_executor._executor
        if executor is not None:
            executor.shutdown(wait=False, kill_workers=True)


@contextlib.contextmanager
def ending_on_signals() -> Iterator[None]:
    """SIGTERM/SIGHUP raise :class:`Terminated` in the block; any exception stops the workers.

    Handlers are only installed from the main thread (the only one Python
    delivers signals to) and the previous ones are restored afterwards.
    """
    installed = {}
    if threading.current_thread() is threading.main_thread():

        def handler(signum, frame):
            raise Terminated(signum)

        for sig in (signal.SIGTERM, signal.SIGHUP):
            installed[sig] = signal.signal(sig, handler)
    try:
        yield
    except BaseException:
        stop_workers()
        raise
    finally:
        for sig, previous in installed.items():
            signal.signal(sig, previous)


def local_results(job: Callable, items: Iterable, n_jobs: int) -> Iterator:
    """``job(i, item)`` for each item on ``n_jobs`` loky workers, yielded as they finish.

    Each worker runs :func:`watch_parent` first, so that it ends with this process.
    """
    from joblib import Parallel, delayed, parallel_config

    with parallel_config(backend="loky", initializer=watch_parent, initargs=(os.getpid(),)):
        parallel = Parallel(n_jobs=n_jobs, return_as="generator_unordered")
        yield from parallel(delayed(job)(i, item) for i, item in enumerate(items))
