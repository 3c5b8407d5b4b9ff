"""The compiled kernels made ready before any clock starts, and compilation kept out of timings.

The eigenray kernels (:mod:`graphslam.acoustics._fastray`) are compiled by
numba on first use: about a minute on a fresh checkout, a second once
numba's cache (``cache=True``, in ``__pycache__`` beside the source, or
``NUMBA_CACHE_DIR``) holds them. Compiled inside an estimator, that minute
would land in the first ping's latency. So :func:`prepare_kernels` compiles
(or loads) the kernels the chosen methods use before the first method runs,
and reports that time on its own; :class:`CompileWatch` tells afterwards
whether anything still compiled while a method was timed, so that such a
latency is flagged rather than shown as the solver's.

Which kernels a method uses is recorded in the estimator registry
(``graphslam.baselines.contract.Method.kernels``, gathered in
:data:`KERNELS_BY_METHOD`), from the entry points the estimators call; an
unknown method gets all of the estimators' kernels.
"""

from __future__ import annotations

import logging
from collections.abc import Iterable

from graphslam.acoustics import _fastray
from graphslam.baselines.contract import METHODS

log_ = logging.getLogger(__name__)

#: Kernel groups (:data:`graphslam.acoustics._fastray.KERNEL_GROUPS`) each method calls,
#: from the estimator registry (``Method.kernels``).
KERNELS_BY_METHOD = {name: method.kernels for name, method in METHODS.items()}


def kernel_groups(methods: Iterable[str]) -> tuple[str, ...]:
    """The kernel groups ``methods`` use, in :data:`~graphslam.acoustics._fastray.KERNEL_GROUPS`
    order.

    >>> kernel_groups(["dead-reckoning", "imm"])
    ('fls',)
    >>> kernel_groups(["isam2", "batch"])
    ('fls', 'fls_many', 'invert')
    """
    wanted: set[str] = set()
    for m in methods:
        wanted.update(KERNELS_BY_METHOD.get(m, _fastray.ESTIMATOR_KERNELS))
    return tuple(g for g in _fastray.KERNEL_GROUPS if g in wanted)


def cache_ready(groups: Iterable[str]) -> bool | None:
    """Whether numba's cache seems to hold the kernels of ``groups`` (None: cannot tell).

    Only for the message before a first, long compilation: it looks for the
    cache index of the kernels the groups call and checks that it belongs to
    the present source (numba's own test, through its private cache objects).
    """
    names = {"fls": "_fls_kernel", "fls_many": "_fls_many_kernel", "invert": "_time_walk_kernel",
             "nearest": "_nearest_kernel", "table": "_table_kernel"}
    try:
        for group in groups:
            dispatcher = getattr(_fastray, names[group])
            if dispatcher.signatures:
                continue
            if not dispatcher._cache._cache_file._load_index():
                return False
        return True
    except Exception:  # numba internals moved: say nothing rather than fail the run
        return None


def prepare_kernels(methods: Iterable[str], *, progress_factory=None) -> dict:
    """Compile (or load from numba's cache) the kernels ``methods`` use; returns what it did.

    Parameters
    ----------
    methods : iterable of str
        Method names (:data:`KERNELS_BY_METHOD`).
    progress_factory : callable, optional
        ``factory(total, description, unit)`` (:mod:`graphslam.studies.progress`): an
        elapsed-only bar while it works.

    Returns
    -------
    dict
        ``compile_s`` (wall-clock seconds), ``compiled`` and ``loaded`` (kernel
        signatures compiled here, loaded from the cache), ``from_cache``
        (nothing compiled), ``groups``. A second call in the same process
        finds everything ready (``compile_s`` near 0, nothing compiled or loaded).
    """
    from graphslam.studies.progress import stage

    groups = kernel_groups(methods)
    if not groups:
        return {"compile_s": 0.0, "compiled": 0, "loaded": 0, "from_cache": True, "groups": []}
    if cache_ready(groups) is False:
        log_.warning(
            "compiling the numba kernels (first run of this checkout: about a minute; "
            "cached for the next runs)"
        )
    with stage(progress_factory, "numba kernels", unit="kernel"):
        done = _fastray.warm_up_kernels(groups)
    return {
        "compile_s": done.seconds,
        "compiled": done.compiled,
        "loaded": done.loaded,
        "from_cache": done.compiled == 0,
        "groups": list(groups),
    }


def describe(info: dict) -> str:
    """One line for the summary: ``compile 52.1 s (33 kernels compiled, now cached)``.

    >>> describe({"compile_s": 0.41, "compiled": 0, "loaded": 3, "groups": ["fls"]})
    'compile 0.4 s (cache)'
    >>> describe({"compile_s": 52.3, "compiled": 40, "loaded": 0, "groups": ["fls"]})
    'compile 52.3 s (40 kernel versions compiled, cached for the next run)'
    >>> describe({"compile_s": 0.0, "compiled": 0, "loaded": 0, "groups": []})
    'compile 0.0 s (none needed)'
    """
    seconds = f"compile {info['compile_s']:.1f} s"
    if not info.get("groups"):
        return seconds + " (none needed)"
    if info["compiled"]:
        return seconds + f" ({info['compiled']} kernel versions compiled, cached for the next run)"
    if info["loaded"]:
        return seconds + " (cache)"
    return seconds + " (already loaded)"


class CompileWatch:
    """Whether numba compiled or loaded a kernel between :meth:`start` and :meth:`changes`.

    Used around each timed method: a kernel that compiles inside it puts the
    compile time into its latency.
    """

    def __init__(self) -> None:
        self._before = _fastray.signature_counts()

    def start(self) -> None:
        self._before = _fastray.signature_counts()

    def changes(self) -> list[str]:
        """Kernels that gained a compiled or loaded version since :meth:`start`."""
        after = _fastray.signature_counts()
        return sorted(name for name, n in after.items() if n > self._before.get(name, 0))
