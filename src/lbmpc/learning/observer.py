"""Luenberger state observer (paper eq. 19–20 with the oracle switched off) and the
:class:`Estimator` protocol every estimator of the package fits."""

from __future__ import annotations

import hashlib
import inspect
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike

from lbmpc._validation import FloatArray, as_matrix, as_square, as_vector
from lbmpc.model import LinearAffineModel

__all__ = ["Estimator", "LuenbergerObserver", "check_estimator", "observer_gain"]


@runtime_checkable
class Estimator(Protocol):
    """What a controller needs of a state estimator: ``x_hat``, ``reset`` and ``update``.

    :class:`lbmpc.learning.dual_ekf.DualEKF`, :class:`LuenbergerObserver` and any object with
    these three members fit (``isinstance(obj, Estimator)``). ``x_hat`` is the
    *predicted* state for the current period (eq. 19); ``update(y, u)`` advances it
    with this period's measurement and the command applied in it; ``reset(x_hat0)``
    restarts from an initial estimate.

    Optional members a controller uses when they are there:

    * ``beta`` and ``reset(x_hat0, beta0)``: the learned parameters β (eq. 25), needed
      by :class:`lbmpc.mpc.controller.LBMPCController` with an oracle that has parameters;
    * ``learning`` (a settable bool), ``input_disturbance`` (offset-free control);
    * ``last_rejected``, ``last_n_rejected``, ``last_message``, ``last_reinitialised``:
      what the last update did with the measurement, for the step's info.

    Examples
    --------
    >>> import numpy as np
    >>> class Copy:  # a "perfect" estimator for a plant that measures its state
    ...     x_hat = np.zeros(2)
    ...     def reset(self, x_hat0): self.x_hat = np.array(x_hat0, dtype=float)
    ...     def update(self, y, u): self.x_hat = np.array(y, dtype=float)
    >>> isinstance(Copy(), Estimator), isinstance(object(), Estimator)
    (True, False)
    """

    @property
    def x_hat(self) -> FloatArray:
        """x̂[n], the predicted state of the current period."""
        ...

    def reset(self, x_hat0: ArrayLike) -> None:
        """Restart from ``x̂[0] = x_hat0``."""
        ...

    def update(self, y: ArrayLike, u: ArrayLike) -> Any:
        """Advance with the measurement ``y[n]`` and the applied ``u[n]``."""
        ...


_ESTIMATOR_MEMBERS = ("x_hat", "reset", "update")


def _has_member(obj: Any, name: str, *, method: bool) -> bool:
    """Whether ``obj`` has ``name`` (a callable one if ``method``), without evaluating a
    property (``isinstance`` with a runtime protocol reads them on Python 3.11)."""
    try:
        attr = inspect.getattr_static(obj, name)
    except AttributeError:
        try:  # served dynamically (__getattr__, a proxy): ask for it
            attr = getattr(obj, name)
        except AttributeError:
            return False
        except Exception:  # it exists but raised: present
            return True
    if method:
        if isinstance(attr, staticmethod | classmethod):
            return True
        return callable(attr)
    return True


def check_estimator(obj: Any, name: str = "estimator", *, needs_beta: bool = False) -> None:
    """Raise a TypeError naming what ``obj`` lacks to be an :class:`Estimator`.

    The same test as ``isinstance(obj, Estimator)``, made without reading ``obj``'s
    properties (an estimator may compute ``x_hat`` only after ``reset``).

    Parameters
    ----------
    obj : object
        The candidate estimator.
    name : str
        The argument's name for the message.
    needs_beta : bool
        Also require ``beta`` (an estimator of the oracle's parameters).

    Raises
    ------
    TypeError
        If a member is missing (or a method is not callable).

    Examples
    --------
    >>> class NoUpdate:
    ...     x_hat = None
    ...     def reset(self, x_hat0): pass
    >>> check_estimator(NoUpdate())
    Traceback (most recent call last):
    ...
    TypeError: estimator must be an Estimator (x_hat, reset(x_hat0), update(y, u)): NoUpdate has no update
    """
    missing = [m for m in _ESTIMATOR_MEMBERS if not _has_member(obj, m, method=m != "x_hat")]
    if missing:
        raise TypeError(f"{name} must be an Estimator (x_hat, reset(x_hat0), update(y, u)): "
                        f"{type(obj).__name__} has no {', '.join(missing)}")
    if needs_beta and not _has_member(obj, "beta", method=False):
        raise TypeError(
            f"{name} {type(obj).__name__} has no beta: an oracle with parameters needs an "
            "estimator of β (e.g. lbmpc.learning.dual_ekf.DualEKF); without one, pass oracle=None "
            "(linear MPC)")


def observer_gain(A: ArrayLike, C: ArrayLike, poles: Sequence[complex]) -> FloatArray:
    """Observer gain ``K̂`` placing the eigenvalues of ``A − K̂ C`` at ``poles``.

    Pole placement on the dual pair ``(A', C')`` by :func:`scipy.signal.place_poles`
    (Yang–Tits). Complex poles must come in conjugate pairs; a pole may be repeated at
    most ``rank(C)`` times.

    Importing :mod:`scipy.signal` costs ~0.8 s, more than the rest of building a
    controller, so the gain is kept on disk, like numba's compiled kernels: in
    ``$LBMPC_CACHE_DIR`` (default ``$XDG_CACHE_HOME/lbmpc`` or ``~/.cache/lbmpc``; an
    empty value switches the cache off), one file per ``(A, C, poles, SciPy version)``,
    the exact bits of the inputs as the key; a file is used only if its gain places the
    poles asked for. A process that finds the file does not import :mod:`scipy.signal`;
    an unreadable, damaged or unwritable cache only costs the import.

    Parameters
    ----------
    A : array_like, shape (n, n)
    C : array_like, shape (p, n)
    poles : sequence of complex, length n

    Returns
    -------
    ndarray, shape (n, p)

    Examples
    --------
    >>> import numpy as np
    >>> A, C = np.array([[1.0, 0.1], [0.0, 1.0]]), np.array([[1.0, 0.0]])
    >>> K_hat = observer_gain(A, C, [0.5, 0.6])
    >>> K_hat
    array([[0.9],
           [2. ]])
    >>> np.sort(np.linalg.eigvals(A - K_hat @ C))
    array([0.5, 0.6])
    """
    Am = as_square(A, "A")
    n = Am.shape[0]
    Cm = as_matrix(C, "C", None, n)
    pv = np.asarray(poles, dtype=complex)
    if pv.shape != (n,):
        raise ValueError(f"poles must have shape ({n},), got {pv.shape}")
    if np.any(np.abs(pv) >= 1.0):
        raise ValueError(f"poles must lie inside the unit circle, got {pv.tolist()}")
    path = _gain_cache_path(Am, Cm, pv)
    if path is not None:
        try:
            cached = np.load(path, allow_pickle=False)
            # A damaged or foreign file must not pass for the gain: its eigenvalues are
            # checked against the poles asked for.
            if (cached.shape == (n, Cm.shape[0]) and cached.dtype == np.float64
                    and _places(Am, Cm, cached, pv)):
                return np.asarray(cached)
        except (OSError, ValueError):
            pass
    from scipy.signal import place_poles

    try:
        res = place_poles(Am.T, Cm.T, pv)
    except ValueError as exc:
        raise ValueError(f"cannot place observer poles {pv.tolist()}: {exc}") from exc
    gain = np.ascontiguousarray(res.gain_matrix.T, dtype=np.float64)
    if path is not None:
        _store_gain(path, gain)
    return gain


def _places(A: FloatArray, C: FloatArray, gain: FloatArray, poles: np.ndarray) -> bool:
    """Whether ``eig(A − gain C)`` are ``poles`` (to 1e-6, each matched once)."""
    eig = np.linalg.eigvals(A - gain @ C)
    left = list(poles)
    for z in eig:
        j = int(np.argmin([abs(z - p) for p in left]))
        if abs(z - left[j]) > 1e-6 * max(1.0, abs(left[j])):
            return False
        left.pop(j)
    return True


def _gain_cache_path(A: FloatArray, C: FloatArray, poles: np.ndarray) -> Path | None:
    """The cache file of :func:`observer_gain` for these inputs (None: cache off)."""
    env = os.environ.get("LBMPC_CACHE_DIR")
    if env is not None and env == "":
        return None
    if env:
        root = Path(env)
    else:
        xdg = os.environ.get("XDG_CACHE_HOME")
        root = (Path(xdg) if xdg else Path.home() / ".cache") / "lbmpc"
    import scipy

    h = hashlib.sha256()
    for part in (A, C, poles):
        arr = np.ascontiguousarray(part)
        h.update(repr((arr.dtype.str, arr.shape)).encode())
        h.update(arr.tobytes())
    h.update(scipy.__version__.encode())
    return root / f"observer-gain-{h.hexdigest()[:32]}.npy"


def _store_gain(path: Path, gain: FloatArray) -> None:
    """Write ``gain`` to ``path`` through a temporary file and a rename; never raises."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
        with open(tmp, "wb") as fh:
            np.save(fh, gain, allow_pickle=False)
        os.replace(tmp, path)
    except OSError:
        pass


class LuenbergerObserver:
    """``x̂[n+1] = A x̂ + B u + k + K̂ (y − C x̂)`` (eq. 19–20 with F = H = z = 0).

    Parameters
    ----------
    model : LinearAffineModel
        Nominal model.
    gain : array_like, shape (n, p)
        Observer gain K̂; ``A − K̂C`` must be Schur stable.
    screen : MeasurementScreen, optional
        Per-channel screening of the measurements, as in the dual EKF
        (:class:`lbmpc.learning.dual_ekf.MeasurementScreen`: innovation gate, stale and
        implausible channels, re-initialisation, covariance-weighted return after a
        gap). Default: only non-finite channels are rejected (no gate).
    channel_names : sequence of str, optional
        Names of the measured channels for :attr:`last_message`.

    Notes
    -----
    The estimate returned by :meth:`update` is the *predicted* state for the step
    in which ``u`` is applied: call ``update(y, u)`` after the command for the
    measurement ``y`` has been chosen. A rejected channel (non-finite, or screened out)
    is left out of the update as if it had not been measured; :attr:`rejected` counts
    the updates with at least one rejected channel and :attr:`last_message` says which
    and why. This is the state part of :class:`lbmpc.learning.dual_ekf.DualEKF` with nothing to
    learn (one frozen zero parameter), so both screen measurements the same way.

    It is an :class:`Estimator`: :class:`lbmpc.mpc.controller.LBMPCController` with it and no
    oracle is linear MPC with this observer.

    Examples
    --------
    >>> import numpy as np
    >>> from lbmpc import quadrotor as quad
    >>> obs = LuenbergerObserver(quad.nominal_model(), quad.observer_gain_quadrotor(),
    ...                          screen=quad.measurement_screen(),
    ...                          channel_names=quad.OUTPUT_NAMES)
    >>> obs.reset(np.r_[np.zeros(8), 1.0, 0.0])
    >>> y = np.array([0.0, 0.0, 0.0, 0.0, 2.0])  # a 1 m spike on the height
    >>> _ = obs.update(y, [0.0, 0.0, quad.HOVER_THRUST])
    >>> obs.last_message
    'measurement rejected: x3 gated (innovation +1, run 1)'
    """

    def __init__(self, model: LinearAffineModel, gain: ArrayLike, screen: Any = None,
                 channel_names: Sequence[str] | None = None) -> None:
        from lbmpc.learning.dual_ekf import DualEKF, EKFTuning, MeasurementScreen
        from lbmpc.learning.oracle import AffineOracle, OracleEntry, OracleParameter

        self.model = model
        self.gain = as_matrix(gain, "gain", model.n_states, model.n_outputs, copy=True)
        rho = float(np.max(np.abs(np.linalg.eigvals(model.A - self.gain @ model.C))))
        if rho >= 1.0:
            raise ValueError(f"A - gain C must be Schur stable, spectral radius is {rho:.4f}")
        if screen is None:
            screen = MeasurementScreen(gate_sigma=np.inf, reinit_after=0)
        elif not isinstance(screen, MeasurementScreen):
            raise TypeError(f"screen must be a MeasurementScreen, got {type(screen).__name__}")
        n, ny = model.n_states, model.n_outputs
        noise = (np.ones(ny) if screen.noise_std is None
                 else np.maximum(np.asarray(screen.noise_std, dtype=float), 1e-12))
        nothing = AffineOracle(n, model.n_inputs,
                               (OracleParameter("unused", (OracleEntry("z", 0),), 0.0, 0.0),))
        tuning = EKFTuning(Xi=np.diag(noise**2), P2_0=np.zeros((n, 1)), P3_0=np.zeros((1, 1)),
                           Upsilon=np.zeros((1, 1)))
        self._ekf = DualEKF(model, nothing, self.gain, tuning, learning=False, screen=screen,
                            channel_names=channel_names)

    @property
    def x_hat(self) -> FloatArray:
        """The current (predicted) state estimate (a copy)."""
        return self._ekf.x_hat

    @property
    def rejected(self) -> int:
        """Updates with at least one rejected channel since the last reset."""
        return self._ekf.n_rejected

    @property
    def screen(self) -> Any:
        """The measurement screening settings."""
        return self._ekf.screen

    @property
    def last_status(self) -> tuple[str, ...]:
        """Outcome of each channel in the last update (``accepted``, ``missing``, …)."""
        return self._ekf.last_status

    @property
    def last_message(self) -> str:
        """What the last update rejected or did and why (empty when every channel was used)."""
        return self._ekf.last_message

    @property
    def last_rejected(self) -> bool:
        """Whether the last update left out at least one channel."""
        return self._ekf.last_rejected

    @property
    def last_n_rejected(self) -> int:
        """Channels the last update left out."""
        return self._ekf.last_n_rejected

    @property
    def last_reinitialised(self) -> bool:
        """Whether the last update re-initialised the state from the measurements."""
        return self._ekf.last_reinitialised

    @property
    def channel_counts(self) -> dict[str, int]:
        """Rejected channel-samples since the last reset, by reason."""
        return self._ekf.channel_counts

    @property
    def n_reinitialisations(self) -> int:
        """Re-initialisations from the measurements since the last reset."""
        return self._ekf.n_reinitialisations

    def reset(self, x_hat0: ArrayLike) -> None:
        """Set the estimate to ``x_hat0`` and clear the counters."""
        self._ekf.reset(x_hat0)

    def innovation(self, y: ArrayLike) -> FloatArray:
        """``ζ = y − C x̂`` (eq. 20), channel by channel (NaN where ``y`` is not finite)."""
        yv = as_vector(y, "y", self.model.n_outputs, finite=False)
        return np.asarray(yv - self.model.C @ self._ekf.x_hat)

    def update(self, y: ArrayLike, u: ArrayLike) -> FloatArray:
        """Advance the estimate one step with measurement ``y`` and applied input ``u``;
        returns x̂[n+1] (a copy)."""
        x_next, _ = self._ekf.update(y, u)
        return x_next
