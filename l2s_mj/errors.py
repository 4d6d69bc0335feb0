"""The one error type that user-facing code raises for bad input, and the checks of plain values."""

from __future__ import annotations

import math
import numbers


class L2SError(Exception):
    """Bad input or an unmet precondition; the CLI prints its message on one line and exits with 2."""


def _shown(value) -> str:
    text = repr(value)
    return text if len(text) <= 60 else f"{text[:57]}..."


def check_int(value, what: str, low: int | None = None, high: int | None = None) -> int:
    """``value`` as an int when it is a true integer (not a bool, float or string) in [low, high]."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise L2SError(f"{what} must be an integer, got {_shown(value)}")
    value = int(value)
    if low is not None and value < low or high is not None and value > high:
        bounds = f">= {low}" if high is None else f"<= {high}" if low is None else f"between {low} and {high}"
        raise L2SError(f"{what} must be {bounds}, got {_shown(value)}")
    return value


def check_float(value, what: str, low: float | None = None, high: float | None = None,
                open_low: bool = False) -> float:
    """``value`` as a float when it is a finite real number in [low, high] ((low, high] with ``open_low``)."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not math.isfinite(float(value)):
        raise L2SError(f"{what} must be a finite number, got {_shown(value)}")
    value = float(value)
    below = low is not None and (value <= low if open_low else value < low)
    if below or high is not None and value > high:
        low_text = "" if low is None else f"{'>' if open_low else '>='} {low}"
        high_text = "" if high is None else f"<= {high}"
        raise L2SError(f"{what} must be {' and '.join(t for t in (low_text, high_text) if t)}, got {value}")
    return value


def check_bool(value, what: str) -> bool:
    if not isinstance(value, bool):
        raise L2SError(f"{what} must be true or false, got {_shown(value)}")
    return value


def check_str(value, what: str, max_length: int = 1000) -> str:
    if not isinstance(value, str) or not value:
        raise L2SError(f"{what} must be a non-empty string, got {_shown(value)}")
    if len(value) > max_length:
        raise L2SError(f"{what} must be at most {max_length} characters, got {len(value)}")
    if any(ord(c) < 32 for c in value):
        raise L2SError(f"{what} must not contain control characters, got {_shown(value)}")
    return value
