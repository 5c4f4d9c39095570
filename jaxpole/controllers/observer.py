"""A state observer in front of any controller: the extended Kalman filter on the model.

The paper's sensor noise (variance 0.01 on every measured state: std 0.1 m, 0.1 m/s,
0.1 rad, 0.1 rad/s) is half the rail's half length on ``x``. Fed the raw measurements,
neither the model-based controller nor the DDPG pair keeps the pole up under it.
`make_filtered` wraps a controller so that it acts on the filter's estimate of the
state instead of on the measurement.

The filter, one sensor sample of period ``h`` (Simon 2006, Sec. 13.2; the paper has no
filter, so the equations are numbered here):

    (F1) prediction  x- = f(x^, u, h)      one RK4 step of Eq. (4) on the filter's
                                           model plant, the last bounded force u held
                                           (by default with the Coulomb term
                                           F_c tanh(x_dot / 0.5 m/s), see below)
    (F2)             P- = A P A^T + Q,     A = df/dx at x^ (``jax.jacfwd``)
    (F3) innovation  nu = y - x-           angle component wrapped to [-pi, pi)
    (F4) gain        K = P- (P- + R)^-1    (all four states are measured: C = I)
    (F5) update      x^ = x- + K nu
    (F6)             P = (I - K) P- (I - K)^T + K R K^T     (Joseph form)

``R`` comes from the sensors (`measurement_covariance`: noise variance plus the
quantisation's ``q^2 / 12``). ``Q`` is the model error: the filter's model is one
plant (the nominal one, or an identified one), the real plant another; the difference
shows up as unknown accelerations. `acceleration_covariance` models them as constant
over a sample with standard deviations ``sigma_cart`` [m/s^2] and ``sigma_pole``
[rad/s^2] (Bar-Shalom, Li and Kirubarajan 2001, Sec. 6.3.3): with
``G = [h^2 / 2, h]^T``, each (position, velocity) block of Q is ``sigma^2 G G^T``.

The first sample starts the filter at the measurement, ``x^ = y``, ``P = R``.

By default the model's Coulomb friction is smooth (``friction="smooth"``, smoothing
0.5 m/s, where the simulator uses the exact stick-slip law). This is a measured
choice. With the DDPG pairs of seeds 0, 2 and 4 at the paper's noise (500 plants of
seed 7), success was 0.93 / 0.89 / 0.93 with the exact law and 0.94 / 0.97 / 0.95
with smoothing 0.5 m/s (0.2 to 2 m/s all lie within about a point of that).

Why it helps is not established. With it, the estimate's rms error while balancing is
*larger* (seed 2's pair, episodes that stay on the rail: [0.057 m, 0.15 m/s, 0.037
rad, 0.10 rad/s] against [0.032, 0.080, 0.021, 0.088] with the exact law). My guess:
near rest the estimated velocity's sign is a coin toss. The exact law then makes the
predicted acceleration jump by ``2 F_c / M`` (about 3.5 m/s^2), and the policy turns
those jumps into force chatter; the smooth law's errors are slow biases instead. The
model-based controller on its own exact model is the opposite case: there the exact
law is right (`OWN_MODEL`).

The filter runs at the sensor period ``sensor_period`` (0.01 s: every simulation step
of `jaxpole.evaluate`), the wrapped controller at its own period with its force held in
between, so a 0.02 s policy acts on an estimate that has used every measurement. The
wrapped controller is unchanged: it sees an estimate where it saw a measurement.

Everything is a pure function of explicit data: `FilterData` holds the wrapped
controller, the model plant and both covariances as pytree leaves, so a batch of
filtered controllers (one model per plant, as for the model-based controller with
exact parameters) vmaps like any controller. ``grad`` flows through the filter.
"""

from __future__ import annotations

import dataclasses
import math
from types import MappingProxyType

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from jaxpole.controller import Controller
from jaxpole.controller import decimation as _decimation
from jaxpole.dynamics import check_friction_mode, wrap_angle
from jaxpole.integrate import step
from jaxpole.params import CartPoleParams
from jaxpole.plant import SAMPLE_PERIOD, Realism

# Settings of `make_filtered` (Q's sigma_cart [m/s^2], sigma_pole [rad/s^2], and the
# model's friction), chosen at the paper's noise on Table-3 plants of seed 7, never
# the scoring plants of seed 123:
# one model (the nominal plant) for any Table-3 plant, the defaults: Q with the DDPG
# pair of seed 3, the smooth Coulomb term (module docstring) with those of seeds 0,
# 2 and 4, 500 plants
NOMINAL_MODEL = MappingProxyType(dict(sigma_cart=3.0, sigma_pole=12.0,
                                      friction="smooth", smoothing=0.5))
# the plant's own parameters (exact or identified) and its own friction law: a
# filter that may trust its model smooths more. The model-based controller with
# exact parameters, 200 plants: 0.89 (sigma 3, 12 with the exact law: 0.28; smooth
# friction with this Q: 0.01, a wrong model trusted)
OWN_MODEL = MappingProxyType(dict(sigma_cart=0.5, sigma_pole=1.0, friction="exact"))


@struct.dataclass
class FilterData:
    """Data of a filtered controller (all pytree leaves).

    Attributes:
      inner: the wrapped `Controller`.
      model: the filter's model plant, `CartPoleParams` (scalar leaves, or ``(B,)``
        in a batch of filtered controllers).
      process_covariance: ``(4, 4)`` Q per sensor sample (F2).
      measurement_covariance: ``(4, 4)`` R (F4, F6).
    """

    inner: Controller
    model: CartPoleParams
    process_covariance: jax.Array
    measurement_covariance: jax.Array


@struct.dataclass
class FilterState:
    """Controller state of a filtered controller.

    Attributes:
      estimate: ``(4,)`` x^ after the last sample [x, x_dot, theta, theta_dot].
      covariance: ``(4, 4)`` P after the last sample.
      force: [N] the bounded force held since the last sample (the model's input).
      started: bool, False until the first sample.
      samples: int32, sensor samples taken so far (the wrapped controller acts at
        every ``decimation``-th one).
      inner: the wrapped controller's own state.
    """

    estimate: jax.Array
    covariance: jax.Array
    force: jax.Array
    started: jax.Array
    samples: jax.Array
    inner: object


def acceleration_covariance(sigma_cart, sigma_pole, period) -> jax.Array:
    """Q of (F2): accelerations unknown to the model, constant over one sample.

    Args:
      sigma_cart: std of the cart's acceleration error [m/s^2].
      sigma_pole: std of the pole's angular acceleration error [rad/s^2].
      period: sample period h [s].
    Returns:
      ``(4, 4)``: blocks ``sigma^2 G G^T`` with ``G = [h^2/2, h]``, zero between the
      cart's and the pole's pair.
    """
    h = jnp.asarray(period, dtype=float)
    g = jnp.stack([0.5 * h * h, h])
    block = jnp.outer(g, g)
    zero = jnp.zeros((2, 2), block.dtype)
    return jnp.block([[sigma_cart**2 * block, zero], [zero, sigma_pole**2 * block]])


def measurement_covariance(realism: Realism) -> jax.Array:
    """R of (F4): ``diag(noise_std^2 + quantisation^2 / 12)``, ``(4, 4)``.

    The quantisation error of a step q is uniform on ``[-q/2, q/2]`` (variance
    ``q^2 / 12``) and independent of the Gaussian noise added after it.
    """
    var = realism.noise_std**2 + realism.quantisation**2 / 12.0
    return jnp.diag(jnp.broadcast_to(var, (4,)))


def _matmul(a, b):
    """``a @ b`` for small matrices as one broadcast multiply and sum: under vmap XLA
    turns it into fused elementwise work instead of thousands of tiny dot kernels
    (`benchmarks/bench_observer.py`)."""
    return jnp.sum(a[:, :, None] * b[None, :, :], axis=1)


def _spd_solve(s, b):
    """``s^-1 b`` for a small symmetric positive definite ``s`` ``(n, n)`` and ``b``
    ``(n, m)``: Cholesky and both triangular solves unrolled into scalar operations,
    which vectorise over a batch where LAPACK-style loops do not."""
    n = s.shape[0]
    low = [[None] * n for _ in range(n)]
    for j in range(n):
        low[j][j] = jnp.sqrt(s[j, j] - sum(low[j][k] ** 2 for k in range(j)))
        for i in range(j + 1, n):
            low[i][j] = (s[i, j] - sum(low[i][k] * low[j][k] for k in range(j))
                         ) / low[j][j]
    z = []
    for i in range(n):
        z.append((b[i] - sum(low[i][k] * z[k] for k in range(i))) / low[i][i])
    x = [None] * n
    for i in reversed(range(n)):
        x[i] = (z[i] - sum(low[k][i] * x[k] for k in range(i + 1, n))) / low[i][i]
    return jnp.stack(x)


def predict(model, estimate, covariance, force, period, process_covariance, *,
            friction: str = NOMINAL_MODEL["friction"],
            smoothing: float = NOMINAL_MODEL["smoothing"]):
    """(F1)-(F2): the a priori estimate and covariance one sample later.

    Args:
      model: one `CartPoleParams` (scalar leaves). estimate: ``(4,)``. covariance:
        ``(4, 4)``. force: applied force [N] held over the sample. period: h [s].
      process_covariance: ``(4, 4)`` Q. friction, smoothing: static, the model's
        friction (`jaxpole.dynamics`; the Jacobian of ``"exact"`` sees the viscous
        part only).
    Returns:
      ``(x-, P-)``.
    """
    def f(s):
        return step(model, s, force, period, method="rk4", friction=friction,
                    smoothing=smoothing)

    prior, jac = f(estimate), jax.jacfwd(f)(estimate)
    return prior, _matmul(_matmul(jac, covariance), jac.T) + process_covariance


def update(prior, prior_covariance, measurement, measurement_covariance):
    """(F3)-(F6): the a posteriori estimate and covariance.

    Args:
      prior: ``(4,)`` x-. prior_covariance: ``(4, 4)`` P-. measurement: ``(4,)`` y.
      measurement_covariance: ``(4, 4)`` R.
    Returns:
      ``(x^, P)``; the angle innovation is wrapped, so a measurement of ``-pi + e``
      against a prior of ``pi - e`` is a small correction.
    """
    innovation = measurement - prior
    innovation = innovation.at[2].set(wrap_angle(innovation[2]))
    s = prior_covariance + measurement_covariance
    gain = _spd_solve(s, prior_covariance).T  # P- S^-1 (both symmetric)
    eye = jnp.eye(4, dtype=prior.dtype)
    keep = eye - gain
    covariance = (_matmul(_matmul(keep, prior_covariance), keep.T)
                  + _matmul(_matmul(gain, measurement_covariance), gain.T))
    return prior + jnp.sum(gain * innovation, axis=1), covariance


def sample(model, estimate, covariance, force, measurement, period,
           process_covariance, measurement_covariance, *,
           friction: str = NOMINAL_MODEL["friction"],
           smoothing: float = NOMINAL_MODEL["smoothing"]):
    """One sensor sample of the filter, (F1)-(F6): `predict` from the last estimate
    with the force held since it, then `update` with the new measurement.

    The step shared by `make_filtered` (in front of a controller) and
    `jaxpole.env.FilteredObservation` (in front of a policy in training).

    Args:
      model: one `CartPoleParams`. estimate: ``(4,)`` x^ after the last sample.
      covariance: ``(4, 4)`` P. force: [N] the bounded force held since then.
      measurement: ``(4,)`` y now. period: h [s]. process_covariance,
      measurement_covariance: ``(4, 4)`` Q and R. friction, smoothing: static.
    Returns:
      ``(x^, P)`` after this sample.
    """
    prior, prior_cov = predict(model, estimate, covariance, force, period,
                               process_covariance, friction=friction,
                               smoothing=smoothing)
    return update(prior, prior_cov, measurement, measurement_covariance)


@dataclasses.dataclass(frozen=True)
class _FilteredInit:
    def __call__(self, data: FilterData, key):
        dtype = data.process_covariance.dtype
        return FilterState(
            estimate=jnp.zeros(4, dtype),
            covariance=jnp.zeros((4, 4), dtype),
            force=jnp.zeros((), dtype),
            started=jnp.zeros((), bool),
            samples=jnp.zeros((), jnp.int32),
            inner=data.inner.init(key),
        )


@dataclasses.dataclass(frozen=True)
class _FilteredAct:
    """Hashable act: equal (no retrace) for equal static settings."""

    period: float
    decimation: int
    friction: str
    smoothing: float

    def __call__(self, data: FilterData, state: FilterState, obs, key):
        obs = jnp.asarray(obs, dtype=state.estimate.dtype)
        est, cov = sample(
            data.model, state.estimate, state.covariance, state.force, obs,
            self.period, data.process_covariance, data.measurement_covariance,
            friction=self.friction, smoothing=self.smoothing,
        )
        est = jnp.where(state.started, est, obs)
        cov = jnp.where(state.started, cov, data.measurement_covariance)

        def acts(inner_state):
            force, inner_state = data.inner.act(inner_state, est, key)
            return jnp.asarray(force, est.dtype).reshape(()), inner_state

        def holds(inner_state):
            return state.force, inner_state

        if self.decimation == 1:
            force, inner = acts(state.inner)
        else:
            force, inner = jax.lax.cond(
                state.samples % self.decimation == 0, acts, holds, state.inner
            )
        # the model's input is the force as the rollout applies it: bounded
        limit = data.model.force_limit
        held = jnp.clip(force, -limit, limit)
        return force, FilterState(
            estimate=est,
            covariance=cov,
            force=held,
            started=jnp.ones((), bool),
            samples=state.samples + 1,
            inner=inner,
        )


def _check_sigma(name, value):
    arr = np.asarray(value, dtype=float)
    if arr.shape != () or not np.isfinite(arr) or arr < 0:
        raise ValueError(
            f"make_filtered: {name} = {value!r} must be a finite scalar >= 0 "
            "(the std of the model's acceleration error)"
        )


def make_filtered(
    controller: Controller,
    model: CartPoleParams,
    realism: Realism,
    *,
    sigma_cart: float = NOMINAL_MODEL["sigma_cart"],
    sigma_pole: float = NOMINAL_MODEL["sigma_pole"],
    sensor_period: float = SAMPLE_PERIOD,
    friction: str = NOMINAL_MODEL["friction"],
    smoothing: float = NOMINAL_MODEL["smoothing"],
) -> Controller:
    """``controller`` acting on the extended Kalman filter's estimate (F1)-(F6).

    Args:
      controller: any `Controller` (its ``period`` a whole multiple of
        ``sensor_period``, or None: it then acts at every sensor sample).
      model: the filter's model plant: `jaxpole.params.nominal()` for a controller
        that must work on any plant (the DDPG pair), an identified plant, or a batch
        ``(B,)`` of plants (one filter each; evaluate with ``batched_controller=True``).
      realism: the sensors the filter is told of (`jaxpole.plant.Realism`); R is
        `measurement_covariance`. Every state needs a variance > 0.
      sigma_cart, sigma_pole: model error, [m/s^2] and [rad/s^2] (Q). The defaults
        are `NOMINAL_MODEL`'s, for a model that is not the plant's own; with the
        plant's own parameters pass ``**OWN_MODEL``.
      sensor_period: [s] the filter's sample period, the returned controller's
        ``period`` (static).
      friction, smoothing: the model's friction (static): by default the smooth
        Coulomb term ``F_c tanh(x_dot / smoothing)`` with smoothing 0.5 m/s.
    Returns:
      A `Controller` with ``period = sensor_period`` and state `FilterState`, named
      ``"<name> + EKF"``.
    """
    if not isinstance(controller, Controller):
        raise TypeError(
            f"make_filtered: controller must be a jaxpole Controller, got "
            f"{type(controller)}"
        )
    if not isinstance(model, CartPoleParams):
        raise TypeError(
            f"make_filtered: model must be CartPoleParams (e.g. "
            f"jaxpole.params.nominal()), got {type(model)}"
        )
    if not isinstance(realism, Realism):
        raise TypeError(
            "make_filtered: realism must be a jaxpole.plant.Realism describing the "
            f"sensors (e.g. paper_sensor_noise()), got {type(realism)}"
        )
    check_friction_mode(friction)
    if not (isinstance(smoothing, int | float) and math.isfinite(smoothing)
            and smoothing > 0):
        raise ValueError(
            f"make_filtered: smoothing = {smoothing!r} must be a finite velocity > 0 "
            "[m/s] (the scale of the model's smooth Coulomb term)"
        )
    _check_sigma("sigma_cart", sigma_cart)
    _check_sigma("sigma_pole", sigma_pole)
    try:
        sensor_period = float(sensor_period)
    except (TypeError, jax.errors.ConcretizationTypeError) as err:
        raise ValueError(
            "make_filtered: sensor_period must be a concrete float [s]"
        ) from err
    if not (math.isfinite(sensor_period) and sensor_period > 0):
        raise ValueError(
            f"make_filtered: sensor_period = {sensor_period!r} must be a finite "
            "period > 0 s"
        )
    try:  # the rollout's rule for a controller's period against its step
        decimation = _decimation(controller.period, sensor_period)
    except ValueError as err:
        raise ValueError(
            f"make_filtered: {err} (the filter's step is sensor_period)"
        ) from err
    r = measurement_covariance(realism)
    # inside a trace (e.g. the training's validation) R is not concrete: no check
    variance = None if isinstance(r, jax.core.Tracer) else np.diag(np.asarray(r))
    if variance is not None and not np.all(variance > 0):
        raise ValueError(
            "make_filtered: the filter needs a measurement variance > 0 for every "
            f"state (noise_std or quantisation); got variances {variance.tolist()} "
            "from realism. With exact sensing there is nothing to filter"
        )
    q = acceleration_covariance(sigma_cart, sigma_pole, sensor_period)
    batch = model.batch_shape
    if len(batch) > 1:
        raise ValueError(
            f"make_filtered: model must be one plant or a batch (B,), got batch shape "
            f"{tuple(batch)}"
        )
    if batch:  # one filter per plant: every leaf carries the batch axis
        inner = [tuple(jnp.shape(x))
                 for x in jax.tree_util.tree_leaves(controller.data)]
        if any(not s or s[0] != batch[0] for s in inner):
            raise ValueError(
                f"make_filtered: model is a batch of {batch[0]} plants (one filter "
                "each), so controller must be one per plant too: every leaf of its "
                f"data with leading axis {batch[0]}; got leaves of shape {inner[:3]}")
        q, r = (jnp.broadcast_to(c, (*batch, 4, 4)) for c in (q, r))
    data = FilterData(inner=controller, model=model, process_covariance=q,
                      measurement_covariance=r)
    return Controller(
        data=data,
        init_fn=_FilteredInit(),
        act_fn=_FilteredAct(period=sensor_period, decimation=decimation,
                            friction=friction, smoothing=float(smoothing)),
        period=sensor_period,
        name=f"{controller.name} + EKF",
    )
