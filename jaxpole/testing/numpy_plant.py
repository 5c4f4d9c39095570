"""An independent NumPy cart-pole plant, written from the paper: the reference that
tests, benchmarks and ``eval/`` check jaxpole against.

It imports only NumPy (nothing of jaxpole), so agreement with `jaxpole.dynamics`,
`jaxpole.integrate` and `jaxpole.simulate` is evidence, not a tautology. Plants are
dicts of the `jaxpole.params.CartPoleParams` field names (floats, or ``(B,)`` arrays
for a batch); states are ``[x, x_dot, theta, theta_dot]`` [m, m/s, rad, rad/s] with
``theta = 0`` upright, forces in N.

* One state, Eq. (4) assembled as a mass matrix and solved with ``numpy.linalg.solve``,
  friction Eq. (5) with an explicit stick test: `derivative`, `rk4`.
* A batch ``(B, 4)``, Eq. (4) solved in closed form (Cramer's rule): `derivative_batch`
  (smooth friction ``k v + F_c tanh(v / v_s)``, or exact friction with the Coulomb
  direction frozen over a step), `rk4_batch`, `rollout_linear_feedback` (``u = -K x``
  clipped to the force limit, the exact-friction step stopping where the velocity
  would reverse).
* The observation side: `features` (Eq. (38)'s five), `wrap`, `measure_lab` (the lab
  rig's encoder quantisation and noise, `LAB_QUANTISATION`, `LAB_NOISE_STD`, drawn by
  NumPy's generator).
"""

from __future__ import annotations

import numpy as np

SMOOTHING = 0.01  # [m/s] velocity scale of the smooth Coulomb term
# the lab rig's sensors [m, m/s, rad, rad/s]: encoder steps, and noise std
LAB_QUANTISATION = np.array([5.7373046875e-05, 0.0, 0.0015339807878856412, 0.0])
LAB_NOISE_STD = np.array([5e-5, 0.01, 5e-4, 0.05])
FRICTIONS = ("none", "smooth", "exact")


def _constants(p):
    return (p[k] for k in ("cart_mass", "pole_mass", "pole_com", "pole_inertia",
                           "gravity"))


def derivative(p: dict, state, force, friction: str = "none",
               smoothing: float = SMOOTHING) -> np.ndarray:
    """``d/dt [x, x_dot, theta, theta_dot]`` of one plant at ``state`` (4,) under a
    ``force`` [N]: Eq. (4) as ``A [x_dd, th_dd] = b``, solved by ``numpy.linalg.solve``.

    ``friction``: ``"none"``, ``"smooth"`` (``k v + F_c tanh(v / smoothing)``) or
    ``"exact"`` (Eq. (5): ``k v + F_c sign(v)``; at ``v == 0`` the cart sticks,
    ``x_dd = 0``, while the force friction must supply to hold it is at most ``F_c``).
    """
    M, m, l, J, g = _constants(p)
    fc, k = p["coulomb_friction"], p["viscous_friction"]
    x, xd, th, thd = (float(v) for v in state)
    mass = np.array([[M + m, m * l * np.cos(th)], [m * l * np.cos(th), J + m * l * l]])
    if friction == "none":
        ff = 0.0
    elif friction == "smooth":
        ff = k * xd + fc * np.tanh(xd / smoothing)
    elif friction == "exact":
        if xd != 0.0:
            ff = k * xd + fc * np.sign(xd)
        else:
            # Force friction must supply to hold the cart: solve Eq. (4) with x_dd = 0.
            thdd0 = m * g * l * np.sin(th) / (J + m * l * l)
            hold = force + m * l * thd**2 * np.sin(th) - m * l * np.cos(th) * thdd0
            if abs(hold) <= fc:
                return np.array([xd, 0.0, thd, thdd0])
            ff = fc * np.sign(hold)
    else:
        raise ValueError(f"friction must be one of {FRICTIONS}, got {friction!r}")
    rhs = np.array([force - ff + m * l * thd**2 * np.sin(th), m * g * l * np.sin(th)])
    xdd, thdd = np.linalg.solve(mass, rhs)
    return np.array([xd, xdd, thd, thdd])


def rk4(p: dict, state, force, dt: float, friction: str = "none",
        n: int = 1) -> np.ndarray:
    """One control step ``dt`` [s] of `derivative` by classical RK4 in ``n`` equal
    sub-steps, the force held."""
    s = np.asarray(state, float)
    h = dt / n
    for _ in range(n):
        k1 = derivative(p, s, force, friction)
        k2 = derivative(p, s + h / 2 * k1, force, friction)
        k3 = derivative(p, s + h / 2 * k2, force, friction)
        k4 = derivative(p, s + h * k3, force, friction)
        s = s + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return s


def coulomb_direction(p: dict, s: np.ndarray, force) -> np.ndarray:
    """Exact friction's Coulomb direction for a batch ``s`` (B, 4): ``sign(v)``
    when moving; at rest 0 (stuck) while the force friction must supply to hold the
    cart is at most ``F_c``, else the sign of that force."""
    ml = p["pole_mass"] * p["pole_com"]
    sin_t, cos_t = np.sin(s[:, 2]), np.cos(s[:, 2])
    th_dd0 = ml * p["gravity"] * sin_t / (p["pole_inertia"] + ml * p["pole_com"])
    hold = force + ml * s[:, 3] ** 2 * sin_t - ml * cos_t * th_dd0
    at_rest = np.where(np.abs(hold) <= p["coulomb_friction"], 0.0, np.sign(hold))
    return np.where(s[:, 1] == 0, at_rest, np.sign(s[:, 1]))


def derivative_batch(p: dict, s: np.ndarray, force, direction=None,
                     smoothing: float | None = SMOOTHING) -> np.ndarray:
    """`derivative` for a batch ``s`` (B, 4), Eq. (4) by Cramer's rule.

    ``direction`` None: smooth friction ``k v + F_c tanh(v / smoothing)``. Otherwise
    exact friction with the given Coulomb direction (B,) (`coulomb_direction`): 0
    is stuck (``x_dd = 0``, the pole pivoting about a fixed cart).
    """
    M, m, l, J, g = _constants(p)
    xd, th, thd = s[:, 1], s[:, 2], s[:, 3]
    coulomb = np.tanh(xd / smoothing) if direction is None else direction
    fr = p["viscous_friction"] * xd + p["coulomb_friction"] * coulomb
    a11, a12, a22 = M + m, m * l * np.cos(th), J + m * l * l
    b1 = force - fr + m * l * thd**2 * np.sin(th)
    b2 = m * g * l * np.sin(th)
    det = a11 * a22 - a12 * a12
    xdd = (a22 * b1 - a12 * b2) / det
    thdd = (a11 * b2 - a12 * b1) / det
    if direction is not None:
        stuck = direction == 0
        xdd, thdd = np.where(stuck, 0.0, xdd), np.where(stuck, b2 / a22, thdd)
    return np.stack([xd, xdd, thd, thdd], axis=1)


def rk4_batch(p: dict, s: np.ndarray, force, dt: float, friction: str = "smooth",
              smoothing: float = SMOOTHING) -> np.ndarray:
    """One RK4 step ``dt`` [s] of a batch (B, 4), the force (B,) held.

    ``friction="exact"``: the Coulomb direction is frozen over the step
    (`coulomb_direction` at its start) and, where the velocity would reverse, the
    cart stops (velocity 0, position advanced by the mean velocity up to the
    reversal); ``"smooth"``: `derivative_batch`'s smooth law.
    """
    if friction not in ("exact", "smooth"):
        raise ValueError(f"friction must be 'exact' or 'smooth', got {friction!r}")
    direction = coulomb_direction(p, s, force) if friction == "exact" else None
    v_s = None if friction == "exact" else s.dtype.type(smoothing)
    k1 = derivative_batch(p, s, force, direction, v_s)
    k2 = derivative_batch(p, s + 0.5 * dt * k1, force, direction, v_s)
    k3 = derivative_batch(p, s + 0.5 * dt * k2, force, direction, v_s)
    k4 = derivative_batch(p, s + dt * k3, force, direction, v_s)
    new = s + (dt / 6) * (k1 + 2 * k2 + 2 * k3 + k4)
    if friction == "exact":
        rev = direction * new[:, 1] < 0
        denom = np.where(rev, s[:, 1] - new[:, 1], 1.0)
        new[:, 0] = np.where(rev, s[:, 0] + 0.5 * s[:, 1] * dt * s[:, 1] / denom,
                             new[:, 0])
        new[:, 1] = np.where(rev, 0.0, new[:, 1])
    return new.astype(s.dtype)


def rollout_linear_feedback(p: dict, s0: np.ndarray, gain: np.ndarray, n_steps: int,
                            dt: float, friction: str = "exact",
                            smoothing: float = SMOOTHING) -> np.ndarray:
    """``u = -K x`` clipped to ``p["force_limit"]`` on B plants (dict of (B,) arrays)
    from ``s0`` (B, 4), one `rk4_batch` step per sample: states (B, N+1, 4)."""
    s = s0.copy()
    traj = np.empty((s.shape[0], n_steps + 1, 4), s.dtype)
    traj[:, 0] = s
    limit = p["force_limit"]
    for i in range(n_steps):
        u = np.clip(-(s @ gain), -limit, limit)
        s = rk4_batch(p, s, u, dt, friction, smoothing)
        traj[:, i + 1] = s
    return traj


def features(s: np.ndarray) -> np.ndarray:
    """Eq. (38)'s observation ``[x, x_dot, sin theta, cos theta, theta_dot]`` of a
    batch (B, 4) -> (B, 5)."""
    return np.stack([s[:, 0], s[:, 1], np.sin(s[:, 2]), np.cos(s[:, 2]), s[:, 3]], 1)


def wrap(a):
    """An angle [rad] wrapped into ``[-pi, pi)``."""
    return (a + np.pi) % (2 * np.pi) - np.pi


def measure_lab(s: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """What the lab rig's sensors read of a batch (B, 4): quantised to
    `LAB_QUANTISATION` (0: none), then Gaussian noise of `LAB_NOISE_STD`."""
    q = LAB_QUANTISATION
    y = np.where(q > 0, np.round(s / np.where(q > 0, q, 1)) * q, s)
    return y + LAB_NOISE_STD * rng.standard_normal(y.shape)
