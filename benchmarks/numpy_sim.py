"""The cart-pole rollout of jaxpole written in vectorised NumPy: the benchmark baseline.

Same model as jaxpole.dynamics / jaxpole.integrate: Eq. (4), RK4 with a held force;
``friction="exact"``: Coulomb direction frozen per step (stick test at rest), stop on
velocity reversal; ``friction="smooth"``: ``k v + F_c tanh(v / v_s)``. Linear feedback
``u = -K x`` clipped to the force limit.
"""

from __future__ import annotations

import numpy as np


def _accel(p, s, force, direction, smoothing=None):
    M, m, l, J, g = (
        p["cart_mass"],
        p["pole_mass"],
        p["pole_com"],
        p["pole_inertia"],
        p["gravity"],
    )
    ml = m * l
    sin_t, cos_t = np.sin(s[:, 2]), np.cos(s[:, 2])
    drive = force + ml * s[:, 3] ** 2 * sin_t
    torque = ml * g * sin_t
    a, b, d = M + m, ml * cos_t, J + ml * l
    if smoothing is not None:  # smooth friction: no stick test, no frozen direction
        coulomb = np.tanh(s[:, 1] / smoothing)
    else:
        coulomb = direction
    rhs_x = drive - (
        p["viscous_friction"] * s[:, 1] + p["coulomb_friction"] * coulomb
    )
    det = a * d - b * b
    x_dd = (d * rhs_x - b * torque) / det
    th_dd = (a * torque - b * rhs_x) / det
    if smoothing is not None:
        return x_dd, th_dd
    stuck = direction == 0
    return np.where(stuck, 0.0, x_dd), np.where(stuck, torque / d, th_dd)


def _direction(p, s, force):
    ml = p["pole_mass"] * p["pole_com"]
    sin_t, cos_t = np.sin(s[:, 2]), np.cos(s[:, 2])
    th_dd0 = ml * p["gravity"] * sin_t / (p["pole_inertia"] + ml * p["pole_com"])
    hold = force + ml * s[:, 3] ** 2 * sin_t - ml * cos_t * th_dd0
    at_rest = np.where(np.abs(hold) <= p["coulomb_friction"], 0.0, np.sign(hold))
    return np.where(s[:, 1] == 0, at_rest, np.sign(s[:, 1]))


def _deriv(p, s, force, direction, smoothing=None):
    x_dd, th_dd = _accel(p, s, force, direction, smoothing)
    return np.stack([s[:, 1], x_dd, s[:, 3], th_dd], axis=1)


def simulate_linear_feedback(
    p: dict, s0: np.ndarray, gain: np.ndarray, n_steps: int, dt,
    friction: str = "exact", smoothing: float = 0.01,
) -> np.ndarray:
    """Roll out B plants (dict of (B,) arrays) from ``s0`` (B, 4) -> (B, N+1, 4).

    ``friction``: ``"exact"`` (stick-slip) or ``"smooth"`` (tanh Coulomb term with
    velocity scale ``smoothing`` [m/s]).
    """
    if friction not in ("exact", "smooth"):
        raise ValueError(f"friction must be 'exact' or 'smooth', got {friction!r}")
    v_s = s0.dtype.type(smoothing) if friction == "smooth" else None
    s = s0.copy()
    traj = np.empty((s.shape[0], n_steps + 1, 4), s.dtype)
    traj[:, 0] = s
    limit = p["force_limit"]
    for i in range(n_steps):
        u = np.clip(-(s @ gain), -limit, limit)
        direction = _direction(p, s, u) if v_s is None else None
        k1 = _deriv(p, s, u, direction, v_s)
        k2 = _deriv(p, s + 0.5 * dt * k1, u, direction, v_s)
        k3 = _deriv(p, s + 0.5 * dt * k2, u, direction, v_s)
        k4 = _deriv(p, s + dt * k3, u, direction, v_s)
        new = s + (dt / 6) * (k1 + 2 * k2 + 2 * k3 + k4)
        if v_s is None:  # exact friction: stop where the velocity would reverse
            rev = direction * new[:, 1] < 0
            denom = np.where(rev, s[:, 1] - new[:, 1], 1.0)
            new[:, 0] = np.where(
                rev, s[:, 0] + 0.5 * s[:, 1] * dt * s[:, 1] / denom, new[:, 0]
            )
            new[:, 1] = np.where(rev, 0.0, new[:, 1])
        s = new.astype(s0.dtype)
        traj[:, i + 1] = s
    return traj
