"""Movement-quality metrics (paper Sec. "Data Preprocessing Pipeline"), pure numpy.

Conventions: a trajectory is ``(T, d)`` positions sampled uniformly at ``fs`` Hz (a ``(T,)`` input is
one channel); a speed profile is ``(T,)`` non-negative. Every function is deterministic and side-effect
free. Smoothness follows Balasubramanian et al., "On the analysis of movement smoothness" (2015):
SPARC and LDLJ are computed exactly as in their reference definitions, so the textbook values hold
(speed ``exp(-5 t^2)``, t in [-1, 1) step 0.01, fs 100: SPARC -1.41403, LDLJ -5.81636).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import signal

F64 = NDArray[np.float64]

_MAD_TO_SIGMA = 1.4826  # MAD of a normal distribution times this is its standard deviation


def _as_trajectory(x: ArrayLike, name: str = "trajectory") -> F64:
    arr = np.asarray(x, dtype=np.float64)
    if arr.ndim == 1:
        arr = arr[:, None]
    if arr.ndim != 2:
        raise ValueError(f"{name} must be (T,) or (T, d), got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} contains NaN or inf; mask or interpolate before computing metrics")
    return arr


def _as_profile(v: ArrayLike, name: str = "speed profile") -> F64:
    arr = np.asarray(v, dtype=np.float64)
    if arr.ndim != 1 or len(arr) < 3:
        raise ValueError(f"{name} must be (T,) with T >= 3, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} contains NaN or inf")
    return arr


def _check_fs(fs: float) -> None:
    if not fs > 0:
        raise ValueError(f"sampling rate fs must be positive, got {fs}")


def derivative(x: ArrayLike, fs: float, order: int = 1) -> F64:
    """The ``order``-th time derivative of a ``(T, d)`` trajectory by repeated forward differences.

    Returns ``(T - order, d)``. Forward differences (not `np.gradient`) so that a single-sample
    glitch stays a single-sample event in every derivative instead of being smeared.
    """
    _check_fs(fs)
    arr = _as_trajectory(x)
    if len(arr) <= order:
        raise ValueError(f"need more than {order} samples for derivative order {order}, got {len(arr)}")
    return np.diff(arr, n=order, axis=0) * fs**order


def speed_profile(x: ArrayLike, fs: float) -> F64:
    """``(T, d)`` positions -> ``(T - 1,)`` speed (norm of the forward-difference velocity)."""
    return np.linalg.norm(derivative(x, fs, 1), axis=1)


@dataclass(frozen=True)
class DerivativeStats:
    """Magnitude statistics of velocity, acceleration and jerk of one trajectory (units of x per s^k)."""

    speed_mean: float
    speed_max: float
    accel_rms: float
    accel_max: float
    jerk_rms: float
    jerk_max: float


def derivative_stats(x: ArrayLike, fs: float) -> DerivativeStats:
    """Mean/max speed and RMS/max acceleration and jerk magnitude of a ``(T, d)`` trajectory (T >= 4)."""
    v, a, j = (np.linalg.norm(derivative(x, fs, k), axis=1) for k in (1, 2, 3))
    return DerivativeStats(
        speed_mean=float(v.mean()),
        speed_max=float(v.max()),
        accel_rms=float(np.sqrt(np.mean(a**2))),
        accel_max=float(a.max()),
        jerk_rms=float(np.sqrt(np.mean(j**2))),
        jerk_max=float(j.max()),
    )


def ldlj(movement: ArrayLike, fs: float, data_type: Literal["speed", "accel"] = "speed") -> float:
    """Log dimensionless jerk of a speed (or acceleration-magnitude) profile; higher is smoother.

    ``LDLJ = -ln( D^p / peak^2 * integral(jerk^2 dt) )`` with ``D = T / fs`` the duration, ``p = 3``
    for speed and ``1`` for acceleration, jerk by second (first) forward differences, and the integral
    as a Riemann sum. A motionless profile has no defined smoothness; it raises.
    """
    _check_fs(fs)
    m = _as_profile(movement)
    peak = np.max(np.abs(m))
    if peak == 0:
        raise ValueError("LDLJ of a motionless profile is undefined (peak is 0)")
    dt = 1.0 / fs
    duration = len(m) * dt
    p, n = {"speed": (3, 2), "accel": (1, 1)}[data_type]
    jerk = np.diff(m, n) / dt**n
    dimensionless = duration**p / peak**2 * np.sum(jerk**2) * dt
    if dimensionless == 0:
        return float("inf")  # a jerk-free profile (constant or linear speed): perfectly smooth
    return float(-np.log(dimensionless))


def sparc(
    speed: ArrayLike, fs: float, pad_level: int = 4, cutoff_hz: float = 10.0, amp_threshold: float = 0.05
) -> float:
    """Spectral arc length of a speed profile; closer to 0 is smoother (always <= 0).

    The magnitude spectrum is taken with zero padding to ``2^(ceil(log2 T) + pad_level)`` points and
    normalised by its peak. The arc is measured over [0, f_c], where f_c is the last frequency at or
    below ``cutoff_hz`` whose normalised magnitude is >= ``amp_threshold`` (the adaptive cut-off;
    frequencies below the first such bin are dropped too), with frequency normalised by that band.
    """
    _check_fs(fs)
    v = _as_profile(speed)
    n_fft = int(2 ** (np.ceil(np.log2(len(v))) + pad_level))
    freq = np.arange(n_fft) * (fs / n_fft)
    mag = np.abs(np.fft.fft(v, n_fft))
    if mag.max() == 0:
        raise ValueError("SPARC of a motionless profile is undefined (zero spectrum)")
    mag = mag / mag.max()
    in_band = freq <= cutoff_hz
    f_sel, m_sel = freq[in_band], mag[in_band]
    above = np.nonzero(m_sel >= amp_threshold)[0]
    f_sel = f_sel[above[0] : above[-1] + 1]
    m_sel = m_sel[above[0] : above[-1] + 1]
    if len(f_sel) < 2:
        return 0.0  # all energy in one bin (a constant speed): no arc, maximally smooth
    df = np.diff(f_sel) / (f_sel[-1] - f_sel[0])
    return float(-np.sum(np.sqrt(df**2 + np.diff(m_sel) ** 2)))


def high_frequency_share(x: ArrayLike, fs: float, cutoff_hz: float) -> float:
    """Share of the power spectral density above ``cutoff_hz``, pooled over channels, in [0, 1].

    The PSD is a Hann-windowed periodogram of each linearly detrended channel of a ``(T, d)`` signal
    (apply it to velocities: jitter then dominates instead of the low-frequency reach). The DC bin is
    excluded. A signal with no power after detrending returns 0.
    """
    _check_fs(fs)
    arr = _as_trajectory(x, "signal")
    if len(arr) < 4:
        raise ValueError(f"PSD needs at least 4 samples, got {len(arr)}")
    residual = signal.detrend(arr, axis=0, type="linear")
    # Round-off left by detrending a straight line is not motion.
    if np.max(np.abs(residual)) <= 1e-9 * max(1.0, float(np.max(np.abs(arr)))):
        return 0.0
    freq, power = signal.periodogram(residual, fs=fs, window="hann", detrend=False, axis=0)
    power = power[1:].sum(axis=1)
    freq = freq[1:]
    total = power.sum()
    return float(power[freq > cutoff_hz].sum() / total)


def robust_zscores(values: ArrayLike, atol: float = 1e-9) -> F64:
    """``(v - median) / (1.4826 * MAD)``; the scale is floored at ``atol`` so constant data gives 0."""
    v = np.asarray(values, dtype=np.float64)
    med = np.median(v)
    scale = max(_MAD_TO_SIGMA * float(np.median(np.abs(v - med))), atol)
    return (v - med) / scale


def motion_spikes(
    x: ArrayLike, fs: float, k: float = 8.0, moving_share: float = 0.1, atol: float = 1e-6
) -> NDArray[np.int64]:
    """Indices of motion spikes in a ``(T, d)`` trajectory.

    Definition (no standard one exists): let ``a_t = ||x_{t+1} - 2 x_t + x_{t-1}|| fs^2`` be the
    acceleration magnitude at sample t (t = 1 .. T-2), and call a sample moving when its speed is at
    least ``moving_share`` of the peak speed. A spike is a sample whose acceleration exceeds the
    moving samples' median by more than ``k`` times their spread (1.4826 MAD), and ``atol`` in any
    case (so numerical noise on a still trajectory is not a spike). The yardstick comes from the
    moving samples only, so long holds (zero acceleration) do not turn every ordinary start and stop
    into a spike, while one glitch in a slow motion still is one. A one-sample jump in position shows
    up as adjacent spikes (t-1 and t); both indices are returned, indexed into ``x``.
    """
    arr = _as_trajectory(x)
    a = np.linalg.norm(derivative(arr, fs, 2), axis=1)
    speed = np.linalg.norm(derivative(arr, fs, 1), axis=1)
    v = np.maximum(speed[:-1], speed[1:])  # the speed on either side of each acceleration sample
    moving = v >= moving_share * v.max() if len(v) and v.max() > 0 else np.zeros(len(a), dtype=bool)
    ref = a[moving] if moving.sum() >= 3 else a
    med = np.median(ref)
    scale = max(_MAD_TO_SIGMA * float(np.median(np.abs(ref - med))), atol)
    return (np.nonzero(((a - med) / scale > k) & (a > atol))[0] + 1).astype(np.int64)


def temporal_entropy(x: ArrayLike, n_bins: int = 10) -> float:
    """Normalised Shannon entropy of how motion is spread over time, in [0, 1].

    Definition (no standard one exists): split the ``(T, d)`` trajectory into ``n_bins`` equal-duration
    segments, let ``m_b`` be the path length travelled in segment b and ``p_b = m_b / sum(m)``; the
    entropy is ``-sum p_b ln p_b / ln n_bins``. 1 means constant progress; values near 0 mean the motion
    happens in a short burst and the rest of the episode is idle. A trajectory that never moves gives 0.
    Independent of the sampling rate, the units and the amplitude of the motion.
    """
    arr = _as_trajectory(x)
    if n_bins < 2:
        raise ValueError(f"n_bins must be >= 2, got {n_bins}")
    if len(arr) <= n_bins:
        raise ValueError(f"need more than n_bins={n_bins} samples, got {len(arr)}")
    steps = np.linalg.norm(np.diff(arr, axis=0), axis=1)
    edges = np.linspace(0, len(steps), n_bins + 1).round().astype(int)
    m = np.add.reduceat(steps, edges[:-1])
    total = m.sum()
    if total <= 0:
        return 0.0
    p = m[m > 0] / total
    return float(-np.sum(p * np.log(p)) / np.log(n_bins))
