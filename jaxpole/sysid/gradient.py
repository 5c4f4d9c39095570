"""Gradient-based identification through the differentiable simulator (optax).

Beyond the paper's least squares: fit every physical parameter the dynamics depend on,
``p = [M+m, ml, J+ml^2, F_c, k]``, by minimising the **multi-step prediction error**
of jaxpole's own integrator (`jaxpole.integrate.step`; stick-slip friction by
default, ``friction="smooth"`` for a loss differentiable everywhere) over windows of
recorded trajectories:

    loss(p) = mean_{window w, step j <= H, state i} ((s_hat - s)_{wji} / sigma_i)^2

where each window starts from a measured state and is simulated ``H`` steps under the
recorded (zero-order-hold) force. Parameters are optimised in log space (they stay
positive) with an optax optimiser inside one ``lax.scan`` (one jit for the whole fit).

Eq. (4) depends on ``M, m, l, J`` only through ``xi = [M+m, ml, J+ml^2]`` (and ``mgl =
ml g``), so only xi and the friction are identifiable; `fit_result_params` turns the
estimate into a `CartPoleParams` by keeping the pole mass ``m`` of a reference plant.
Cross-checked against `identify_inertial`/`identify_friction` in
tests/test_sysid_gradient.py.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import optax
from flax import struct

from jaxpole.integrate import step
from jaxpole.params import CartPoleParams

PARAM_NAMES = ("total_mass", "pole_moment", "pole_inertia_pivot", "coulomb", "viscous")


@struct.dataclass
class GradientFit:
    """Result of a gradient fit.

    Attributes:
      estimate: ``(5,)`` ``[M+m, ml, J+ml^2, F_c, k]`` [kg, kg m, kg m^2, N, N s/m].
      loss: final loss (normalised mean squared prediction error).
      history: ``(n_iter,)`` loss per iteration.
      grad_norm: norm of the final gradient (in log parameters).
      finite: whether the fit stayed finite.
    """

    estimate: jax.Array
    loss: jax.Array
    history: jax.Array
    grad_norm: jax.Array
    finite: jax.Array

    @property
    def xi(self):
        return self.estimate[..., :3]


def _plant(p, reference: CartPoleParams):
    """A CartPoleParams with xi and friction ``p`` and the reference's pole mass."""
    a, ml, d, fc, k = p[0], p[1], p[2], p[3], p[4]
    m = jnp.asarray(reference.pole_mass, p.dtype)
    l = ml / m
    return CartPoleParams.tree_unflatten(None, [
        a - m, m, l, d - ml * l, jnp.asarray(reference.gravity, p.dtype), fc, k,
        jnp.asarray(reference.rail_half_length, p.dtype),
        jnp.asarray(reference.force_limit, p.dtype)])


def fit_result_params(fit: GradientFit, reference: CartPoleParams) -> CartPoleParams:
    """The fitted plant as `CartPoleParams` (pole mass taken from ``reference``)."""
    return _plant(fit.estimate, reference)


def _windows(n, horizon, stride):
    starts = jnp.arange(0, n - horizon, stride)
    return starts


def prediction_loss(p, states, forces, reference, *, dt, horizon, stride, scale,
                    substeps=2, smoothing=0.01, method="rk4", friction="exact"):
    """Multi-step prediction error of plant ``p`` (see module doc). Differentiable.

    Args:
      p: ``(5,)`` ``[M+m, ml, J+ml^2, F_c, k]``.
      states: ``(B, N, 4)`` measured states; forces: ``(B, N)`` applied force [N]
        held over each step. reference: plant giving g, the pole mass and limits.
      dt: sample step [s]; horizon, stride, substeps: static ints; scale: ``(4,)``
        normalisation of the state errors. friction: static model mode (see
        `jaxpole.dynamics`): ``"exact"`` (stick-slip; the loss is piecewise smooth
        and its gradient, zero through the stick test, is what Adam follows) or
        ``"smooth"`` (tanh Coulomb term, differentiable everywhere, but biased on
        stick-slip data).
    """
    plant = _plant(p, reference)
    n = states.shape[1]
    starts = _windows(n, horizon, stride)

    def window(traj, force, i):
        s0 = traj[i]
        fs = jax.lax.dynamic_slice(force, (i,), (horizon,))
        target = jax.lax.dynamic_slice(traj, (i + 1, 0), (horizon, 4))

        def body(s, f):
            s = step(plant, s, f, dt, method=method, substeps=substeps,
                     friction=friction, smoothing=smoothing)
            return s, s

        _, pred = jax.lax.scan(body, s0, fs)
        return jnp.mean(((pred - target) / scale) ** 2)

    per = jax.vmap(lambda tr, fo: jax.vmap(lambda i: window(tr, fo, i))(starts))(
        states, forces)
    return jnp.mean(per)


def make_gradient_fit(*, dt=0.01, horizon=20, stride=10, n_iter=300,
                      learning_rate=0.03, substeps=2, smoothing=0.01,
                      friction="exact",
                      optimizer: optax.GradientTransformation | None = None):
    """Build ``fit(p0, data, reference, scales=None) -> GradientFit``.

    The settings are static (closure); the returned function is jitted. ``p0`` ``(5,)``
    is the starting guess ``[M+m, ml, J+ml^2, F_c, k]`` (e.g. least-squares estimates
    or a nominal plant, `initial_guess`). ``data`` is a tuple of groups
    ``(states (B, N, 4), forces (B, N))`` (groups may differ in B and N, e.g. a swing
    and a set of pushes); the loss is the mean over groups. ``scales`` (one ``(4,)``
    per group) default to each group's per-state standard deviation. Default
    optimiser: Adam with a cosine-decayed ``learning_rate`` (in log parameters).
    """
    if optimizer is None:
        optimizer = optax.adam(optax.cosine_decay_schedule(learning_rate, n_iter,
                                                           alpha=0.05))
    opt = optimizer

    @jax.jit
    def fit(p0, data, reference, scales=None):
        data = tuple((jnp.asarray(s_), jnp.asarray(f_, jnp.asarray(s_).dtype))
                     for s_, f_ in data)
        if scales is None:
            scales = tuple(jnp.std(s_.reshape(-1, 4), axis=0) + 1e-6
                           for s_, _ in data)
        q0 = jnp.log(jnp.asarray(p0, data[0][0].dtype))

        def loss_q(q):
            total = 0.0
            for (s_, f_), sc in zip(data, scales, strict=True):
                total = total + prediction_loss(
                    jnp.exp(q), s_, f_, reference, dt=dt, horizon=horizon,
                    stride=stride, scale=sc, substeps=substeps, smoothing=smoothing,
                    friction=friction)
            return total / len(data)

        value_and_grad = jax.value_and_grad(loss_q)

        def body(carry, _):
            q, opt_state = carry
            loss, g = value_and_grad(q)
            g = jnp.where(jnp.isfinite(g), g, 0.0)
            updates, opt_state = opt.update(g, opt_state, q)
            return (optax.apply_updates(q, updates), opt_state), loss

        (q, _), history = jax.lax.scan(body, (q0, opt.init(q0)), None, length=n_iter)
        loss, g = value_and_grad(q)
        return GradientFit(estimate=jnp.exp(q), loss=loss, history=history,
                           grad_norm=jnp.linalg.norm(g),
                           finite=jnp.isfinite(loss) & jnp.all(jnp.isfinite(q)))

    return fit


def initial_guess(params: CartPoleParams) -> jax.Array:
    """``[M+m, ml, J+ml^2, F_c, k]`` of a plant (a starting point for the fit)."""
    M, m = params.cart_mass, params.pole_mass
    l, J = params.pole_com, params.pole_inertia
    return jnp.stack([M + m, m * l, J + m * l**2, params.coulomb_friction,
                      params.viscous_friction]).astype(jnp.result_type(float))
