"""An independent cart-pole integrator for the identification tests (NumPy, float64).

Not jaxpole's code: its own mass-matrix solve of Eq. (4), a Karnopp stick-slip friction
model (stuck while ``|v| < v_stick`` and the holding force is below F_c) instead of
jaxpole's sign-change projection, and fine-step semi-implicit Euler (default
1e-4 s, 100 sub-steps per 0.01 s sample) instead of RK4. Vectorised over a batch of
runs. The tests at the bottom check it against physics (energy, momentum), not against
jaxpole.
"""

from __future__ import annotations

import numpy as np

NOMINAL = dict(M=1.06, m=0.12, l=0.22, J=0.12 * 0.22**2 / 3, g=9.81, Fc=2.04, k=4.26)


def accelerations(p, v, th, w, force, v_stick=1e-5):
    """Accelerations of the cart-pole with Karnopp friction; arrays of a batch."""
    M, m, l, J, g, Fc, k = (p[n] for n in ("M", "m", "l", "J", "g", "Fc", "k"))
    a, d = M + m, J + m * l * l
    b = m * l * np.cos(th)
    det = a * d - b * b
    drive = force + m * l * w * w * np.sin(th)
    torque = m * g * l * np.sin(th)
    # holding force: with the cart fixed the pole accelerates at torque / d
    hold = drive - b * torque / d
    slow = np.abs(v) < v_stick
    stuck = slow & (np.abs(hold) <= Fc)
    direction = np.where(slow, np.sign(hold), np.sign(v))
    fric = np.where(stuck, 0.0, Fc * direction + k * v)
    rhs = drive - fric
    xdd = (d * rhs - b * torque) / det
    wdd = (a * torque - b * rhs) / det
    xdd = np.where(stuck, 0.0, xdd)
    wdd = np.where(stuck, torque / d, wdd)
    return xdd, wdd, stuck


def simulate(p, state0, force_fn, n_samples, dt=0.01, fine=1e-4):
    """Sample a batch of runs every ``dt`` with semi-implicit Euler steps of ``fine``.

    ``state0``: ``(B, 4)``; ``force_fn(k, sampled_state (B, 4)) -> (B,)`` the force held
    over sample interval k (a zero-order hold, like a digital controller).
    Returns the sampled states ``(n_samples, B, 4)`` and forces ``(n_samples, B)``.
    """
    sub = int(round(dt / fine))
    h = dt / sub
    s = np.array(state0, float)
    out = np.zeros((n_samples,) + s.shape)
    forces = np.zeros((n_samples, s.shape[0]))
    for kk in range(n_samples):
        out[kk] = s
        f = np.broadcast_to(np.asarray(force_fn(kk, s.copy()), float), s.shape[:1])
        forces[kk] = f
        if kk == n_samples - 1:
            break
        x, v, th, w = s.T.copy()
        for _ in range(sub):
            xdd, wdd, stuck = accelerations(p, v, th, w, f)
            v_new = np.where(stuck, 0.0, v + h * xdd)
            # Karnopp: a sign change of v inside a step ends at rest
            v_new = np.where(v * v_new < 0, 0.0, v_new)
            v = v_new
            w = w + h * wdd
            x = x + h * v
            th = th + h * w
        s = np.stack([x, v, th, w], axis=1)
    return out, forces


def pushes(forces, p=NOMINAL, n_samples=151, dt=0.01, start=-0.2, travel=0.4):
    """Constant-force pushes from rest, pole hanging; list of (t, x, F, theta)."""
    forces = np.asarray(forces, float)
    s0 = np.tile([start, 0.0, np.pi, 0.0], (forces.size, 1))
    states, _ = simulate(p, s0, lambda k, s: forces, n_samples, dt)
    t = dt * np.arange(n_samples)
    out = []
    for i, f in enumerate(forces):
        keep = np.cumprod(np.abs(states[:, i, 0] - start) <= travel) > 0
        out.append((t[keep], states[keep, i, 0], float(f), states[keep, i, 2]))
    return out


def swing(p=NOMINAL, n_samples=200, dt=0.01, amplitude=1.0, compensate=True):
    """A swing excited by ``amplitude cos(w t)`` plus friction feed-forward."""
    omega = np.sqrt(p["m"] * p["g"] * p["l"] / (p["J"] + p["m"] * p["l"] ** 2))

    def force(k, s):
        u = amplitude * np.cos(omega * dt * k)
        v = s[:, 1]
        if not compensate:
            return np.full(v.shape, u)
        direction = np.where(np.abs(v) > 1e-9, np.sign(v), np.sign(u))
        return u + p["Fc"] * direction + p["k"] * v

    states, forces = simulate(p, np.array([[0.0, 0.0, np.pi, 0.0]]), force,
                              n_samples, dt)
    return dt * np.arange(n_samples), states[:, 0], forces[:, 0]


def xi(p=NOMINAL):
    return np.array([p["M"] + p["m"], p["m"] * p["l"], p["J"] + p["m"] * p["l"] ** 2])


# ----------------------------------------------------------------------------------
# The reference integrator checked against physics (not against jaxpole)
# ----------------------------------------------------------------------------------


def test_reference_conserves_energy_and_momentum_without_friction():
    p = dict(NOMINAL, Fc=0.0, k=0.0)
    s0 = np.array([[0.0, 0.3, 2.5, 1.0]])
    states, _ = simulate(p, s0, lambda k, s: 0.0, 101, dt=0.01, fine=1e-5)
    x, v, th, w = states[:, 0].T
    ml = p["m"] * p["l"]
    a, b, d = p["M"] + p["m"], ml * np.cos(th), p["J"] + ml * p["l"]
    energy = 0.5 * a * v**2 + 0.5 * d * w**2 + b * v * w + ml * p["g"] * np.cos(th)
    momentum = a * v + b * w
    assert np.ptp(energy) < 1e-3 * np.abs(energy).max()
    assert np.ptp(momentum) < 1e-3


def test_reference_sticks_below_coulomb_and_slides_above():
    p = NOMINAL
    s0 = np.tile([0.0, 0.0, np.pi, 0.0], (2, 1))
    states, _ = simulate(p, s0, lambda k, s: np.array([1.5, 3.0]), 21)
    assert np.all(states[:, 0, 0] == 0.0)  # 1.5 N < F_c: never moves
    assert states[-1, 1, 0] > 0.01  # 3 N > F_c: slides
