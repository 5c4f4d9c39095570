"""Model validation: multi-step prediction of a log by jaxpole's own simulator.

The test users trust most: start the identified model from the logged state at many
instants, drive it with the logged force (zero-order hold, as the rig applies it) for
a horizon, and compare with what the log did next. Integration by
`jaxpole.integrate.step` (RK4, exact stick-slip friction of Eq. 5 with the identified
F_c and k), so the model validated is exactly the one a controller would be designed
on and simulated with.

Reported per horizon (default 0.2, 0.5, 1 s): the RMS over the start instants of the
cart position error [m] and of the pole angle error [rad] at the end of the horizon,
and the same for the "hold" predictor (the state at the start, kept), so a score
below the hold predictor's means the model predicts the motion at all.

Also `derivative_ls`, the plain baseline route: Savitzky-Golay derivatives of the
positions and an ordinary least-squares fit of Eq. (4) (no filtering), and
`plant_for`, a plant with given ``xi`` and friction for the simulator.
"""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from jaxpole.integrate import step
from jaxpole.params import CartPoleParams
from jaxpole.sysid import status as st
from jaxpole.sysid.inertial import InertialResult, inertial_status, scaled_lstsq

DEFAULT_HORIZONS = (0.2, 0.5, 1.0)  # [s]


@struct.dataclass
class Validation:
    """Prediction errors of one model on one log (H horizons).

    Attributes:
      horizons: ``(H,)`` [s]. x_rms, theta_rms: ``(H,)`` RMS error at the end of each
        horizon over the start instants [m], [rad]. hold_x_rms, hold_theta_rms: the
        same for the hold predictor. n_starts: number of start instants.
    """

    horizons: jax.Array
    x_rms: jax.Array
    theta_rms: jax.Array
    hold_x_rms: jax.Array
    hold_theta_rms: jax.Array
    n_starts: jax.Array

    def as_dict(self) -> dict:
        return {f"{float(h):g}s": dict(x_rms=float(a), theta_rms=float(b),
                                       hold_x_rms=float(c), hold_theta_rms=float(d))
                for h, a, b, c, d in zip(np.asarray(self.horizons),
                                         np.asarray(self.x_rms),
                                         np.asarray(self.theta_rms),
                                         np.asarray(self.hold_x_rms),
                                         np.asarray(self.hold_theta_rms),
                                         strict=True)}


def plant_for(xi, coulomb, viscous, gravity=9.81) -> CartPoleParams:
    """A plant with ``xi = [M+m, ml, J+ml^2]`` and friction, for the simulator.

    Eq. (4) depends on the masses only through xi, so the split is free; this one
    takes ``m = 2 (ml)^2 / (J+ml^2)`` (then ``l = (J+ml^2)/(2 ml)`` and
    ``J = (J+ml^2)/2 > 0``), capped at half of M+m. Traceable.
    """
    xi = jnp.asarray(xi)
    total, ml, inertia = xi[0], xi[1], xi[2]
    m = jnp.minimum(2 * ml**2 / inertia, 0.5 * total)
    com = ml / m
    dtype = xi.dtype
    return CartPoleParams.tree_unflatten(None, [
        total - m, m, com, inertia - m * com**2, jnp.asarray(gravity, dtype),
        jnp.asarray(coulomb, dtype), jnp.asarray(viscous, dtype),
        jnp.asarray(1e9, dtype), jnp.asarray(1e9, dtype)])


@functools.partial(jax.jit, static_argnames=("n_steps",))
def predict(plant, states, force, starts, dt, *, n_steps):
    """Open-loop predictions ``(S, n_steps + 1, 4)`` from ``states[starts]`` under the
    logged ``force`` (``force[k]`` held over step k). Jittable, vmapped over starts."""

    def one(i):
        fs = jax.lax.dynamic_slice(force, (i,), (n_steps,))

        def body(s, f):
            s = step(plant, s, f, dt)
            return s, s

        _, traj = jax.lax.scan(body, states[i], fs)
        return jnp.concatenate([states[i][None], traj])

    return jax.vmap(one)(starts)


def validate(plant: CartPoleParams, t, states, force, *, horizons=DEFAULT_HORIZONS,
             stride=0.1, mask=None) -> Validation:
    """Multi-step prediction errors of ``plant`` on a log (module doc).

    Args:
      plant: the identified model (`plant_for`). t: ``(N,)`` uniform [s].
      states: ``(N, 4)`` logged states (angle unwrapped, velocities differentiated).
      force: ``(N,)`` logged force [N]. horizons: seconds. stride: spacing of the
        start instants [s]. mask: ``(N,)`` bool, start only where True (e.g. the
        informative part); the whole horizon must lie inside the log.
    """
    t = np.asarray(t, float)
    dt = float(t[1] - t[0])
    steps = [max(1, int(round(h / dt))) for h in horizons]
    n_max = max(steps)
    n = t.shape[0]
    if n <= n_max + 1:
        raise ValueError(
            f"the log ({(n - 1) * dt:g} s) is shorter than the longest validation "
            f"horizon ({max(horizons):g} s)")
    every = max(1, int(round(stride / dt)))
    cand = np.arange(0, n - n_max - 1, every)
    if mask is not None:
        cand = cand[np.asarray(mask, bool)[cand]]
    if cand.size == 0:
        raise ValueError("no validation start instants inside the window")
    states = jnp.asarray(states)
    dtype = states.dtype
    force = jnp.asarray(force, dtype)
    pred = predict(plant, states, force, jnp.asarray(cand), jnp.asarray(dt, dtype),
                   n_steps=n_max)
    idx = jnp.asarray(cand)[:, None] + jnp.asarray(steps)[None, :]
    meas = states[idx]  # (S, H, 4)
    at = pred[:, jnp.asarray(steps)]
    start = states[jnp.asarray(cand)][:, None, :]

    def rms(a, b, i):
        return jnp.sqrt(jnp.mean((a[..., i] - b[..., i]) ** 2, axis=0))

    return Validation(horizons=jnp.asarray(horizons, dtype),
                      x_rms=rms(at, meas, 0), theta_rms=rms(at, meas, 2),
                      hold_x_rms=rms(start, meas, 0),
                      hold_theta_rms=rms(start, meas, 2),
                      n_starts=jnp.asarray(cand.size))


def plot_validation(path, t, states, force, plants: dict, *, horizon=1.0,
                    title="") -> None:
    """Write `validation_png` to ``path`` atomically (`jaxpole.files`)."""
    from jaxpole.files import atomic_write_bytes

    atomic_write_bytes(path, validation_png(t, states, force, plants,
                                            horizon=horizon, title=title))


def validation_png(t, states, force, plants: dict, *, horizon=1.0,
                   title="") -> bytes:
    """A predicted-vs-measured figure as PNG bytes: the log's x, theta and force
    ``(N,)``, and each model's open-loop predictions restarted from the log every
    ``horizon`` s (``plants``: name -> `CartPoleParams`)."""
    import io

    from matplotlib.figure import Figure

    t = np.asarray(t, float)
    dt = float(t[1] - t[0])
    n_steps = max(1, int(round(horizon / dt)))
    starts = np.arange(0, t.shape[0] - n_steps - 1, n_steps)
    states_j = jnp.asarray(states)
    fig = Figure(figsize=(11, 8))
    axes = fig.subplots(3, 1, sharex=True)
    axes[0].plot(t, np.asarray(states)[:, 0], "k", lw=1.2, label="measured")
    axes[1].plot(t, np.asarray(states)[:, 2], "k", lw=1.2, label="measured")
    axes[2].plot(t, np.asarray(force), "k", lw=0.8)
    for (name, plant), color in zip(plants.items(), ("C0", "C1", "C2", "C3"),
                                    strict=False):
        pred = np.asarray(predict(plant, states_j,
                                  jnp.asarray(force, states_j.dtype),
                                  jnp.asarray(starts),
                                  jnp.asarray(dt, states_j.dtype), n_steps=n_steps))
        for j, i in enumerate(starts):
            tt = t[i:i + n_steps + 1]
            lab = name if j == 0 else None
            axes[0].plot(tt, pred[j, :, 0], color, lw=0.9, label=lab)
            axes[1].plot(tt, pred[j, :, 2], color, lw=0.9, label=lab)
    axes[0].set_ylabel("x [m]")
    axes[1].set_ylabel("theta [rad] (unwrapped)")
    axes[2].set_ylabel("force [N]")
    axes[2].set_xlabel("t [s]")
    axes[0].legend(loc="upper right", fontsize=8)
    axes[0].set_title(title or f"open-loop predictions restarted every {horizon:g} s")
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    return buf.getvalue()


# --------------------------------------------------------------------------------------
# Baseline route: Savitzky-Golay derivatives + least squares
# --------------------------------------------------------------------------------------


def savgol_coefficients(window: int, order: int, deriv: int, h: float) -> np.ndarray:
    """Savitzky-Golay convolution weights for the ``deriv``-th derivative at the
    window's centre (least-squares polynomial of ``order`` through ``window``
    samples spaced ``h``)."""
    half = window // 2
    k = np.arange(-half, half + 1) * h
    vander = np.vander(k, order + 1, increasing=True)
    pinv = np.linalg.pinv(vander)
    return pinv[deriv] * math.factorial(deriv)


def savgol_derivatives(t, q, *, window=11, order=3):
    """``(q_smooth, q_d, q_dd)`` of samples ``q`` ``(N,)`` by Savitzky-Golay filters
    (the ``window//2`` samples at each end are edge values: mask them out)."""
    h = float(np.asarray(t)[1] - np.asarray(t)[0])
    out = []
    for d in range(3):
        c = jnp.asarray(savgol_coefficients(window, order, d, h)[::-1], q.dtype)
        out.append(jnp.convolve(q, c, mode="same"))
    return tuple(out)


def savgol_rows(t, x, theta, *, weight=None, window=11, order=3):
    """What the Savitzky-Golay baselines regress on: the unwrapped angle, the
    derivatives ``x_d, x_dd, th_d, th_dd`` and the row weight ``w`` (1 where the
    filter window fits inside the log and ``weight > 0``, else 0); all ``(N,)``."""
    theta = jnp.unwrap(theta)
    _, xd, xdd = savgol_derivatives(t, x, window=window, order=order)
    _, thd, thdd = savgol_derivatives(t, theta, window=window, order=order)
    n = x.shape[0]
    half = window // 2
    idx = jnp.arange(n)
    w = ((idx >= half) & (idx < n - half)).astype(x.dtype)
    if weight is not None:
        w = w * (jnp.asarray(weight) > 0)
    return theta, xd, xdd, thd, thdd, w


def _derivative_ls_fit(t, x, theta, force, coulomb, viscous, gravity, weight, window,
                       order):
    theta, xd, xdd, thd, thdd, w = savgol_rows(t, x, theta, weight=weight,
                                               window=window, order=order)
    c, s = jnp.cos(theta), jnp.sin(theta)
    zero = jnp.zeros_like(x)
    cart = jnp.stack([xdd, c * thdd - s * thd**2, zero], axis=1)
    pole = jnp.stack([zero, c * xdd - gravity * s, thdd], axis=1)
    rhs_c = force - coulomb * jnp.sign(xd) - viscous * xd
    a = jnp.concatenate([cart, pole])
    b = jnp.concatenate([rhs_c, zero])
    ww = jnp.concatenate([w, w])
    xi = scaled_lstsq(a, b, ww)
    rel = []
    for rows, rhs in ((cart, rhs_c), (pole, zero)):
        r = (rows @ xi - rhs) * w
        terms = jnp.concatenate([rows * xi, rhs[:, None]], axis=1) * w[:, None]
        rel.append(jnp.linalg.norm(r) / jnp.maximum(jnp.linalg.norm(terms), 1e-300))
    return xi, jnp.stack(rel), a, b, ww


def derivative_ls(t, x, theta, force, *, coulomb=0.0, viscous=0.0, gravity=9.81,
                  weight=None, window=11, order=3):
    """The plain baseline: Savitzky-Golay derivatives + least squares of Eq. (4).

    Rows (every sample with weight > 0, ends excluded): cart
    ``[x_dd, cos th th_dd - sin th th_d^2, 0] xi = F - F_c sgn(x_d) - k x_d`` and pole
    ``[0, cos th x_dd - g sin th, th_dd] xi = 0``. Returns ``(xi (3,),
    relative residual per equation (2,))``. Jittable (window, order static).
    """
    xi, rel, _, _, _ = _derivative_ls_fit(t, x, theta, force, coulomb, viscous,
                                          gravity, weight, window, order)
    return xi, rel


def identify_derivative_ls(t, x, theta, force, *, coulomb=0.0, viscous=0.0,
                           gravity=9.81, weight=None, window=11, order=3,
                           max_condition=1e4, max_relative_residual=0.1,
                           max_relative_std=0.05) -> InertialResult:
    """`derivative_ls` as an `InertialResult`, its status by the rule of the
    filter route (`jaxpole.sysid.inertial.inertial_status`: finite, rank,
    physical, residual per equation, condition, relative standard error), so both
    routes are judged alike. ``residual`` and ``relative_residual`` are over both
    equations' rows; ``raw_condition`` of the unscaled rows. Jittable (window,
    order static); inputs ``(N,)`` arrays, finite.
    """
    xi, rel_eq, a, b, ww = _derivative_ls_fit(t, x, theta, force, coulomb, viscous,
                                              gravity, weight, window, order)
    res = (a @ xi - b) * ww
    n_rows = jnp.sum(ww > 0).astype(a.dtype)
    n = x.shape[0]
    groups = jnp.concatenate([jnp.zeros((n,), jnp.int32), jnp.ones((n,), jnp.int32)])
    rel_sd = st.relative_std_error(a, b, xi, ww, groups, 2)
    cond = st.scaled_condition(a, ww)
    sv = jnp.linalg.svd(a * ww[:, None], compute_uv=False)
    finite = (jnp.all(jnp.isfinite(x)) & jnp.all(jnp.isfinite(theta))
              & jnp.all(jnp.isfinite(force)))
    status = inertial_status(xi, finite, cond, n_rows, rel_eq, rel_sd,
                             max_condition=max_condition,
                             max_relative_residual=max_relative_residual,
                             max_relative_std=max_relative_std)
    return InertialResult(
        xi=xi, residual=jnp.linalg.norm(res) / jnp.sqrt(jnp.maximum(n_rows, 1.0)),
        relative_residual=jnp.linalg.norm(res) / jnp.maximum(
            jnp.linalg.norm(b * ww), 1e-300),
        condition=cond, raw_condition=jnp.where(sv[-1] > 0, sv[0] / sv[-1], jnp.inf),
        n_rows=n_rows, status=status, equation_residual=rel_eq, relative_std=rel_sd)
