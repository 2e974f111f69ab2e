"""Proxy-based sliding mode control (PSMC) of trap motion, vectorised over traps.

Kikuuwe, Yasukouchi, Fujimoto, Yamamoto, "Proxy-based sliding mode control: a safer
extension of PID position control", IEEE T-RO 26(4) 670-683, 2010. A virtual proxy is
coupled to the plant by a PID "spring" and driven towards the desired position by a
sliding-mode force bounded by ``F``: for small errors it acts like PID, from large
(saturating) errors it returns along the sliding surface ``σ = 0`` (an exponential of time
constant ``H``) without overshoot.

On the rig the plant is a ring electrode (trap) whose velocity we command: the output
``τ`` is a trap velocity in µm/s, bounded by the safe speed of the bead it carries
(``speed_fraction · v_esc``). Discrete law (backward Euler, period ``T``; ``e`` is the
proxy error, ``s`` its integral; derivation in ``docs/rig.md``)::

    σ   = (p_d − p) + (H/T)·[(p_d − p_d,prev) − (p − p_prev)]
    K_c = K_d + K_p·T + K_i·T²
    τ*  = [K_c·σ + (K_p·H + K_i·H·T − K_d)·e_prev] / (H + T) + K_i·s_prev
    τ   = τ*·min(1, F/‖τ*‖)                 (2-D: clipped to the disc of radius F)
    e   = [K_d·e_prev + T·(τ − K_i·s_prev)] / K_c ;   s = s_prev + T·e
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["PSMC", "PSMCGains"]


@dataclass(frozen=True)
class PSMCGains:
    """Gains of the discrete PSMC law.

    Attributes:
        kp: Proportional gain K_p, 1/s (velocity per µm of error).
        ki: Integral gain K_i, 1/s².
        kd: Derivative gain K_d (dimensionless: velocity per velocity).
        h: Sliding-surface time constant H, s (the speed of the overshoot-free return
            from a saturated error).
    """

    kp: float = 15.0
    ki: float = 0.5
    kd: float = 0.02
    h: float = 0.05

    def __post_init__(self) -> None:
        for name in ("kp", "ki", "kd", "h"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and np.isfinite(v) and v >= 0):
                raise ValueError(f"PSMCGains.{name} must be a finite number >= 0, got {v!r}")
        if self.kp == 0 and self.kd == 0 and self.ki == 0:
            raise ValueError("PSMCGains: kp, ki and kd cannot all be 0")


class PSMC:
    """PSMC of ``N`` points in 2-D with per-point output bounds.

    Args:
        period_s: Control period T, s (the camera period on the rig).
        speed_limits: ``(N,)`` bound F of ``‖τ‖`` per point (µm/s).
        gains: The gains (default :class:`PSMCGains`).

    Raises:
        ValueError: for ``period_s <= 0`` or negative / non-finite limits.
    """

    def __init__(
        self, period_s: float, speed_limits: np.ndarray, gains: PSMCGains | None = None
    ) -> None:
        if not (np.isfinite(period_s) and period_s > 0):
            raise ValueError(f"period_s must be > 0, got {period_s}")
        f = np.asarray(speed_limits, dtype=np.float64).reshape(-1)
        if not np.isfinite(f).all() or (f < 0).any():
            raise ValueError(f"speed_limits must be finite and >= 0, got {f}")
        self.period_s = float(period_s)
        self.limits = f
        self.gains = PSMCGains() if gains is None else gains
        n = len(f)
        self.e = np.zeros((n, 2))
        self.s = np.zeros((n, 2))
        self._p_prev: np.ndarray | None = None
        self._pd_prev: np.ndarray | None = None

    @property
    def n(self) -> int:
        """Number of controlled points."""
        return len(self.limits)

    def reset(self, position: np.ndarray, desired: np.ndarray | None = None) -> None:
        """Forget the past: zero proxy error and integral, start at ``position``."""
        p = self._points(position, "position")
        self.e = np.zeros((self.n, 2))
        self.s = np.zeros((self.n, 2))
        self._p_prev = p.copy()
        self._pd_prev = p.copy() if desired is None else self._points(desired, "desired").copy()

    def hold(self, which: np.ndarray, position: np.ndarray, desired: np.ndarray) -> None:
        """Restart the points ``which`` (bool ``(N,)``) at rest (after a held frame)."""
        if self._p_prev is None or self._pd_prev is None:
            self.reset(position, desired)
            return
        self.e[which] = 0.0
        self.s[which] = 0.0
        self._p_prev[which] = position[which]
        self._pd_prev[which] = desired[which]

    def update(self, desired: np.ndarray, measured: np.ndarray) -> np.ndarray:
        """One step of the law: the bounded outputs ``τ`` ``(N, 2)`` (µm/s).

        Args:
            desired: ``(N, 2)`` desired positions p_d.
            measured: ``(N, 2)`` measured positions p.
        """
        pd = self._points(desired, "desired")
        p = self._points(measured, "measured")
        if self._p_prev is None or self._pd_prev is None:
            self.reset(p, pd)
        assert self._p_prev is not None and self._pd_prev is not None
        g, t = self.gains, self.period_s
        kc = g.kd + g.kp * t + g.ki * t * t
        sigma = (pd - p) + (g.h / t) * ((pd - self._pd_prev) - (p - self._p_prev))
        tau_star = (kc * sigma + (g.kp * g.h + g.ki * g.h * t - g.kd) * self.e) / (
            g.h + t
        ) + g.ki * self.s
        norm = np.hypot(tau_star[:, 0], tau_star[:, 1])
        with np.errstate(divide="ignore", invalid="ignore"):
            scale = np.where(norm > self.limits, self.limits / norm, 1.0)
        tau = tau_star * scale[:, None]
        self.e = (g.kd * self.e + t * (tau - g.ki * self.s)) / kc
        self.s = self.s + t * self.e
        self._p_prev = p.copy()
        self._pd_prev = pd.copy()
        return tau

    def _points(self, value: np.ndarray, name: str) -> np.ndarray:
        arr = np.asarray(value, dtype=np.float64)
        if arr.shape != (self.n, 2) or not np.isfinite(arr).all():
            raise ValueError(f"{name} must be a finite ({self.n}, 2) array, got {arr.shape}")
        return arr
