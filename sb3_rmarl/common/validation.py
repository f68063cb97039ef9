"""Argument checks, written once: each raises a one-line ``ValueError`` that names the argument and shows
what it got (``"gda_steps must be an integer >= 1, got 0"``).

``bool`` is a subclass of ``int`` in Python, so every numeric check refuses ``True`` and ``False``
explicitly; NumPy scalars count as numbers, since users pass them from arrays and configs.
"""

from __future__ import annotations

from typing import Any

import numpy as np


def describe(value: Any) -> str:
    """A one-line, short description of a user input for an error message: its ``repr``, or for a long
    or multi-line one (an array) its type and shape."""
    text = repr(value)
    if "\n" in text or len(text) > 60:
        shape = getattr(value, "shape", None)
        return f"<{type(value).__name__}{'' if shape is None else f' of shape {tuple(shape)}'}>"
    return text


def require(condition: bool, name: str, wanted: str, value: Any) -> None:
    """Raise ``ValueError("<name> must be <wanted>, got <value>")`` unless ``condition``."""
    if not condition:
        raise ValueError(f"{name} must be {wanted}, got {describe(value)}")


def is_integer(value: Any) -> bool:
    """An ``int`` or NumPy integer, not a ``bool``."""
    return isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_))


def is_number(value: Any) -> bool:
    """An ``int``, ``float`` or NumPy real number, not a ``bool``."""
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, (bool, np.bool_))


def check_integer(name: str, value: Any, minimum: int | None = None) -> int:
    """``value`` as an ``int``, refused unless it is an integer (``>= minimum`` when given)."""
    wanted = "an integer" if minimum is None else f"an integer >= {minimum}"
    require(is_integer(value) and (minimum is None or value >= minimum), name, wanted, value)
    return int(value)


def check_number(name: str, value: Any, minimum: float | None = None, positive: bool = False) -> float:
    """``value`` as a ``float``, refused unless it is a number (``> 0`` with ``positive``, ``>= minimum``
    when given); NaN is never accepted with a bound."""
    if positive:
        wanted, ok = "a positive number", is_number(value) and value > 0
    elif minimum is not None:
        wanted, ok = f"a number >= {minimum:g}", is_number(value) and value >= minimum
    else:
        wanted, ok = "a number", is_number(value)
    require(bool(ok), name, wanted, value)
    return float(value)


def check_probability(name: str, value: Any) -> float:
    """``value`` as a ``float`` in ``[0, 1]``."""
    require(is_number(value) and 0 <= value <= 1, name, "a probability in [0, 1]", value)
    return float(value)


def check_bool(name: str, value: Any) -> bool:
    """``value`` itself, refused unless it is ``True`` or ``False`` (not 0, 1 or a string)."""
    require(isinstance(value, bool), name, "True or False", value)
    return value
