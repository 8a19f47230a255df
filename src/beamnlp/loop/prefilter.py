"""Reference prefilter: a third-order set-point shaper, started at the measured angle.

    theta_f = omega^3 / (s + omega)^3  theta_target

i.e. theta_f''' = omega^3 (theta_target - theta_f) - 3 omega^2 theta_f' - 3 omega theta_f'',
started at theta_f(0) = theta(0) with zero rate and acceleration (bumpless: the law sees no
step in its reference). The law uses r(t) = G_th G_pot theta_f(t). Its closed form is

    theta_f(t) = theta_target + (theta(0) - theta_target) e^{-w t} (1 + w t + (w t)^2 / 2).

The shaper sits outside the feedback loop, so it changes no closed-loop eigenvalue; its own
triple pole at -omega is kept left of max_real by choosing omega >= -max_real. The peak
acceleration it asks for is 0.231 omega^2 |theta_target - theta(0)| (at t = 0.586/omega),
which is what bounds the amplifier input of a stiff loop on a large slew.
"""
from __future__ import annotations

import numpy as np


def shaped_reference(t, theta0: float, theta_target: float, omega: float) -> np.ndarray:
    """theta_f(t) (rad) of the third-order shaper, for times t (s) >= 0."""
    t = np.asarray(t, dtype=float)
    wt = omega * np.clip(t, 0.0, None)
    return theta_target + (theta0 - theta_target) * np.exp(-wt) * (1.0 + wt + 0.5 * wt ** 2)


def peak_acceleration(theta0: float, theta_target: float, omega: float) -> float:
    """Largest |theta_f''| (rad/s^2) of the shaped reference."""
    tau = 2.0 - np.sqrt(2.0)
    return float(abs(theta_target - theta0) * omega ** 2 * np.exp(-tau) * (tau - 0.5 * tau ** 2))
