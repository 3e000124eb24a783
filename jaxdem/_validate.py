"""Host-side input validation with messages that name the parameter.

Checks run only on concrete values: inside ``jit``/``grad`` the same
constructors receive tracers and the checks are skipped (the values were
checked when the concrete objects were first built).
"""

from __future__ import annotations

import numpy as np
import jax


def is_concrete(x) -> bool:
    return not isinstance(x, jax.core.Tracer)


def require(name: str, value, ok, allowed: str) -> None:
    """Raise ``ValueError`` if ``ok(value)`` is false anywhere.

    Args:
      name: the parameter as the user spells it, e.g. ``"Material.poisson"``.
      value: array-like to check (skipped if it is a tracer).
      ok: vectorised predicate on a NumPy array.
      allowed: human description of the admissible set, e.g. ``"in (-1, 0.5)"``.
    """
    if not is_concrete(value):
        return
    arr = np.asarray(value)
    good = np.asarray(ok(arr), dtype=bool)
    if not np.all(good):
        bad = arr[~good] if arr.ndim else arr
        where = "" if arr.ndim == 0 else f" at index {np.argwhere(~good)[0].tolist()}"
        first = np.ravel(bad)[0].item()  # a Python scalar: "nan", not "np.float64(nan)"
        raise ValueError(f"{name} must be {allowed}; got {first!r}{where}")


def require_finite(name: str, value) -> None:
    require(name, value, np.isfinite, "finite (no NaN or inf)")


def indices(name: str, value) -> None:
    """Refuse non-integer material indices (a float index would be truncated to another material)."""
    if not np.all(np.mod(np.asarray(value), 1) == 0):
        raise ValueError(f"{name} must be integer indices into the Materials table; got {np.asarray(value).tolist()!r}")


def real(name: str, value) -> float:
    """``value`` as a float, refusing what is not a real scalar (a string, a bool, an array, None)."""
    try:
        arr = np.asarray(value)
    except Exception:  # noqa: BLE001 - anything numpy cannot read is not a number
        arr = np.asarray(None)
    if arr.ndim != 0 or arr.dtype.kind not in "iuf":
        raise ValueError(f"{name} must be a real number; got {value!r}")
    return float(arr)


def count(name: str, value, minimum: int = 1) -> int:
    """An integer >= ``minimum`` (an int, or a float with an integer value such as 500.0)."""
    try:
        v = real(name, value)
    except ValueError:
        v = None
    if v is None or not np.isfinite(v) or int(v) != v or v < minimum:
        allowed = "a positive integer" if minimum == 1 else f"an integer >= {minimum}"
        raise ValueError(f"{name} must be {allowed}; got {value!r}")
    return int(v)
