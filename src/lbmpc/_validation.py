"""One place for argument checking, so every error reads the same way.

Every public entry point converts its array arguments through :func:`as_array`,
which names the argument and states the expected and actual shape or range,
e.g. ``"B must have shape (10, 3), got (10, 2)"``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]

__all__ = [
    "FloatArray",
    "all_finite",
    "as_array",
    "as_matrix",
    "as_square",
    "as_vector",
    "check_positive",
    "check_range",
    "check_stabilizing",
    "frozen_array",
]


def _shape_text(shape: Sequence[int | None]) -> str:
    parts = ["n" if s is None else str(s) for s in shape]
    if len(parts) == 1:
        return f"({parts[0]},)"
    return "(" + ", ".join(parts) + ")"


def as_array(
    value: ArrayLike,
    name: str,
    shape: Sequence[int | None] | None = None,
    *,
    finite: bool = True,
    copy: bool = False,
) -> FloatArray:
    """Convert ``value`` to a float64 array and check its shape and finiteness.

    Parameters
    ----------
    value : array_like
        The argument to convert.
    name : str
        The argument's name, used in error messages.
    shape : sequence of int or None, optional
        Expected shape; ``None`` in an entry accepts any length on that axis.
    finite : bool, default True
        Reject NaN and infinite entries.
    copy : bool, default False
        Always return a fresh array (then safe to freeze or mutate).

    Returns
    -------
    numpy.ndarray
        A float64 array.

    Raises
    ------
    TypeError
        If ``value`` cannot be converted to a float array.
    ValueError
        If the shape differs from ``shape`` or entries are not finite.
    """
    try:
        arr = np.array(value, dtype=np.float64, copy=copy) if copy else np.asarray(
            value, dtype=np.float64
        )
    except (TypeError, ValueError) as exc:
        raise TypeError(f"{name} must be a real numeric array, got {type(value).__name__}") from exc
    if shape is not None and (arr.ndim != len(shape) or any(
        s is not None and a != s for a, s in zip(arr.shape, shape, strict=False)
    )):
        raise ValueError(f"{name} must have shape {_shape_text(shape)}, got {arr.shape}")
    if finite and not np.all(np.isfinite(arr)):
        bad = int(np.size(arr) - np.count_nonzero(np.isfinite(arr)))
        raise ValueError(f"{name} must be finite, got {bad} non-finite entr{'y' if bad == 1 else 'ies'}")
    return arr


def as_vector(value: ArrayLike, name: str, length: int | None = None, **kw: Any) -> FloatArray:
    """Convert to a 1-D float array of the given length (scalars are not promoted)."""
    return as_array(value, name, (length,), **kw)


def as_matrix(
    value: ArrayLike, name: str, rows: int | None = None, cols: int | None = None, **kw: Any
) -> FloatArray:
    """Convert to a 2-D float array with the given number of rows and columns."""
    return as_array(value, name, (rows, cols), **kw)


def as_square(value: ArrayLike, name: str, n: int | None = None, **kw: Any) -> FloatArray:
    """Convert to a square 2-D float array of size ``n`` (any size when ``None``)."""
    arr = as_array(value, name, (n, n) if n is not None else (None, None), **kw)
    if arr.shape[0] != arr.shape[1]:
        raise ValueError(f"{name} must be square, got shape {arr.shape}")
    return arr


def check_positive(value: float, name: str, *, strict: bool = True) -> float:
    """Return ``float(value)`` if it is finite and positive (non-negative if not strict)."""
    v = float(value)
    ok = np.isfinite(v) and (v > 0 if strict else v >= 0)
    if not ok:
        want = "> 0" if strict else ">= 0"
        raise ValueError(f"{name} must be finite and {want}, got {value!r}")
    return v


def check_range(value: float, name: str, low: float, high: float) -> float:
    """Return ``float(value)`` if it lies in the closed interval [low, high]."""
    v = float(value)
    if not (np.isfinite(v) and low <= v <= high):
        raise ValueError(f"{name} must lie in [{low}, {high}], got {value!r}")
    return v


def all_finite(a: np.ndarray) -> bool:
    """``np.isfinite(a).all()``, fast for the short float vectors of a control step.

    The sum of a 1-D array's entries is finite when every entry is (``inf``, NaN or an
    overflow of the sum send it to the exact check): ~0.15 µs for a 10-vector, against
    ~1.2 µs for ``np.isfinite(a).all()`` and ~0.9 µs for ``a @ a`` (numpy's per-call cost).

    Examples
    --------
    >>> all_finite(np.array([1.0, 2.0])), all_finite(np.array([1.0, np.nan]))
    (True, False)
    >>> all_finite(np.array([1e308, 1e308]))  # the sum overflows, the entries do not
    True
    """
    if a.ndim == 1 and math.isfinite(sum(a.tolist())):
        return True
    return bool(np.isfinite(a).all())


def frozen_array(value: ArrayLike) -> FloatArray:
    """A read-only float64 copy of ``value`` (the caller's array stays writable and unshared)."""
    out = np.array(value, dtype=np.float64, copy=True)
    out.setflags(write=False)
    return out


def check_stabilizing(A: np.ndarray, B: np.ndarray, K: np.ndarray, name: str) -> None:
    """``A + B K`` must be Schur stable (the paper's sign, ``u = K x``).

    Raises
    ------
    ValueError
        Naming ``name``, with the spectral radius, and the likely cause: a gain of the
        other sign convention (python-control's and :func:`lbmpc.model.dlqr`'s
        ``u = −K x``; pass ``-K`` or :func:`lbmpc.model.dlqr_paper`'s gain).
    """
    rho = float(np.max(np.abs(np.linalg.eigvals(A + B @ K)))) if A.size else 0.0
    if not rho < 1.0:
        flipped = float(np.max(np.abs(np.linalg.eigvals(A - B @ K)))) if A.size else 0.0
        hint = (" A − B K is stable: the gain has python-control's sign (u = −K x, as "
                "lbmpc.dlqr returns it); pass -K or lbmpc.dlqr_paper's gain"
                if flipped < 1.0 else "")
        raise ValueError(f"{name} must stabilise the model with u = {name} x (the paper's "
                         f"sign): the spectral radius of A + B {name} is {rho:.4g} >= 1.{hint}")

