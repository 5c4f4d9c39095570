"""Independent NumPy reference of the cart-pole equations, written from the paper.

Not derived from jaxpole's code: Eq. (4) is assembled as a mass matrix and solved with
``numpy.linalg.solve``; friction is Eq. (5) with an explicit stick test.
"""

import numpy as np


def np_derivative(p: dict, state, force, friction="none", smoothing=0.01):
    M, m, l, J, g = (
        p[k] for k in ("cart_mass", "pole_mass", "pole_com", "pole_inertia", "gravity")
    )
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
        raise ValueError(friction)
    rhs = np.array([force - ff + m * l * thd**2 * np.sin(th), m * g * l * np.sin(th)])
    xdd, thdd = np.linalg.solve(mass, rhs)
    return np.array([xd, xdd, thd, thdd])


def np_rk4(p, state, force, dt, friction="none", n=1):
    s = np.asarray(state, float)
    h = dt / n
    for _ in range(n):
        k1 = np_derivative(p, s, force, friction)
        k2 = np_derivative(p, s + h / 2 * k1, force, friction)
        k3 = np_derivative(p, s + h / 2 * k2, force, friction)
        k4 = np_derivative(p, s + h * k3, force, friction)
        s = s + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return s
