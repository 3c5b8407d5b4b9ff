"""Range checks of configuration dataclasses: errors that name the field and the value.

Every estimator's config checks itself in ``__post_init__`` with
:func:`check_config`, so a bad value is refused where it is made (a study
file, ``--config``, a notebook), not when a run reaches it.
"""

from __future__ import annotations

import math


def check_config(config, *, positive=(), non_negative=(), probability=(), integer_min=None):
    """Raise ``ValueError`` naming the field for out-of-range config values.

    Parameters
    ----------
    config : dataclass instance
    positive, non_negative, probability : sequence of str
        Field names that must be finite and > 0, finite and >= 0, in [0, 1].
    integer_min : dict, optional
        Field name -> smallest allowed integer value.
    """
    name = type(config).__name__
    for f in positive:
        v = getattr(config, f)
        if v is None:
            continue
        if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
            raise ValueError(f"{name}.{f} = {v!r} must be a finite number > 0")
    for f in non_negative:
        v = getattr(config, f)
        if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0):
            raise ValueError(f"{name}.{f} = {v!r} must be a finite number >= 0")
    for f in probability:
        v = getattr(config, f)
        if not (isinstance(v, int | float) and 0.0 <= v <= 1.0):
            raise ValueError(f"{name}.{f} = {v!r} must be in [0, 1]")
    for f, lo in (integer_min or {}).items():
        v = getattr(config, f)
        if v is None:
            continue
        if isinstance(v, bool) or not isinstance(v, int) or v < lo:
            raise ValueError(f"{name}.{f} = {v!r} must be an integer >= {lo}")


def check_flags(config, *names) -> None:
    """Raise ``ValueError`` naming the field for a flag that is not a bool."""
    for f in names:
        v = getattr(config, f)
        if not isinstance(v, bool):
            raise ValueError(f"{type(config).__name__}.{f} = {v!r} must be true or false")


def check_choice(config, name: str, choices) -> None:
    """Raise ``ValueError`` naming the field for a value outside ``choices``."""
    v = getattr(config, name)
    if v not in choices:
        options = ", ".join(repr(c) for c in choices)
        raise ValueError(f"{type(config).__name__}.{name} = {v!r}: one of {options}")
