"""Argument checks shared by the core: every bad value raises and names itself."""

from __future__ import annotations

import math


def finite(name: str, value: float) -> float:
    """Return ``value`` as float, or raise ValueError if it is NaN or infinite."""
    v = float(value)
    if not math.isfinite(v):
        raise ValueError(f'{name} must be finite, got {value!r}')
    return v


def positive(name: str, value: float) -> float:
    """Return ``value`` if it is finite and > 0."""
    v = finite(name, value)
    if v <= 0.0:
        raise ValueError(f'{name} must be > 0, got {value!r}')
    return v


def non_negative(name: str, value: float) -> float:
    """Return ``value`` if it is finite and >= 0."""
    v = finite(name, value)
    if v < 0.0:
        raise ValueError(f'{name} must be >= 0, got {value!r}')
    return v


def positive_or_inf(name: str, value: float) -> float:
    """Return ``value`` if it is > 0; +inf is allowed and means 'no limit'."""
    v = float(value)
    if math.isnan(v) or v <= 0.0:
        raise ValueError(f'{name} must be > 0 (inf for no limit), got {value!r}')
    return v


def choice(name: str, value: str, allowed: tuple[str, ...]) -> str:
    """Return ``value`` if it is one of ``allowed``."""
    if value not in allowed:
        raise ValueError(f'unknown {name} {value!r}; expected one of {", ".join(allowed)}')
    return value
