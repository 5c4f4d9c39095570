"""Wrappers over the environment core, each owning its state (gymnax's style).

Every wrapper has the core's signatures (``reset``, ``step``, ``reset_env``,
``step_env``, ``default_params``, ``observation_size``, ``core_state``, ``true_state``);
compose by nesting, e.g. ``ObservationHistory(FilteredObservation(CartPole("balance")),
3)``.

* `HangingStarts`: a fraction of the episodes start from the hanging rest.
* `ObservationNoise`: Gaussian sensor noise (Sec. 4.3) on the features or on the state.
* `FilteredObservation`: the features of the extended Kalman filter's estimate.
* `ObservationHistory`: the last ``k`` observations, newest first, ``(k * obs,)``.
* `Handover`: a frozen balancer acts while ``|theta| < threshold``; its weights are data
  in the params (`HandoverParams`)."""

from __future__ import annotations

import dataclasses
import numbers
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from jaxpole.controller import SWITCH_ANGLE
from jaxpole.controllers.observer import (
    NOMINAL_MODEL,
    acceleration_covariance,
    measurement_covariance,
    sample,
)
from jaxpole.dynamics import check_friction_mode
from jaxpole.env.core import OBS_SIZE, Environment, check_action, features
from jaxpole.env.history import fresh, push
from jaxpole.params import CartPoleParams, nominal
from jaxpole.plant import PAPER_NOISE_VARIANCE, SAMPLE_PERIOD, Realism, measure

NOISE_SPACES = ("observation", "state")


class Wrapper(Environment):
    """Base of the wrappers: attributes it does not define come from ``env``."""

    def __init__(self, env: Environment):
        if not isinstance(env, Environment):
            raise TypeError(
                f"{type(self).__name__}: env must be a jaxpole.env Environment "
                f"(CartPole or a wrapper), got {type(env)}")
        self._env = env

    def __getattr__(self, name):
        if name.startswith("__") or name == "_env":
            raise AttributeError(name)
        return getattr(self._env, name)

    @property
    def step_uses_key(self) -> bool:
        return self._env.step_uses_key

    @property
    def unwrapped(self) -> Environment:
        env = self._env
        return env.unwrapped if isinstance(env, Wrapper) else env

    @property
    def default_params(self):
        return self._env.default_params

    def reset_env(self, key, params):
        return self._env.reset_env(key, params)

    def step_env(self, key, state, action, params):
        return self._env.step_env(key, state, action, params)

    def core_state(self, state):
        return self._env.core_state(state)

    def __repr__(self):
        return f"{type(self).__name__}({self._env!r})"


def _variance(name, variance, size):
    var = np.asarray(variance, dtype=float)
    if var.shape not in ((), (size,)):
        raise ValueError(
            f"{name}: variance must be a scalar or shape ({size},), got shape "
            f"{var.shape}")
    var = np.broadcast_to(var, (size,))
    if not np.all(np.isfinite(var)) or np.any(var < 0):
        raise ValueError(
            f"{name}: variance = {var.tolist()} is invalid: must be finite and >= 0")
    return var


def _fraction(name, fraction) -> float:
    """``fraction`` as a float, or ValueError unless it is a real number in [0, 1]."""
    if (isinstance(fraction, bool) or not isinstance(fraction, numbers.Real)
            or not 0.0 <= fraction <= 1.0):
        raise ValueError(f"{name}: fraction = {fraction!r} is invalid: must be a "
                         "number in [0, 1]")
    return float(fraction)


def _check_features(name, env):
    if env.observation_size != OBS_SIZE:
        raise ValueError(
            f"{name} observes the plant's state: it must wrap an environment whose "
            f"observation is the {OBS_SIZE} exact features (CartPole), got "
            f"observation_size {env.observation_size}")


class HangingStarts(Wrapper):
    """A ``fraction`` of the episodes start from the pole hanging at rest, the cart
    centred and still: ``[0, 0, pi, 0]``, the centre of Sec. 5.3.1's trial starts; the
    other episodes, and every episode's plant, as the core draws them. On the swing-up
    core only, and directly.

    The hanging rest is its own mirror image, and a push weaker than the Coulomb
    friction leaves the cart there; exploring starts never draw it
    (``docs/training-decisions.md``)."""

    def __init__(self, env: Environment, fraction: float):
        super().__init__(env)
        if isinstance(env, Wrapper) or getattr(env, "task", None) != "swingup":
            raise ValueError(
                f"HangingStarts must wrap the swing-up core CartPole('swingup') "
                f"directly (it replaces the core's start state), got {env!r}")
        self.fraction = _fraction("HangingStarts", fraction)

    def reset_env(self, key, params):
        k_env, k_rest = jax.random.split(key)
        obs, state = self._env.reset_env(k_env, params)
        dtype = state.state.dtype
        hanging = jnp.asarray([0.0, 0.0, np.pi, 0.0], dtype)
        s0 = jnp.where(jax.random.uniform(k_rest, (), dtype) < self.fraction,
                       hanging, state.state)
        return features(s0).astype(obs.dtype), state.replace(state=s0)

    def __repr__(self):
        return f"HangingStarts({self._env!r}, fraction={self.fraction})"


class ObservationNoise(Wrapper):
    """Gaussian sensor noise of ``variance`` on the observation (stateless).

    Args:
      env: the environment; for ``space="state"`` its observation must be the five
        features (the core), which this wrapper replaces by those of the measured
        state.
      variance: scalar, or per component: ``(obs,)`` for ``"observation"``, ``(4,)``
        ``[x, x_dot, theta, theta_dot]`` for ``"state"`` (default 0.01, Sec. 4.3).
      space: ``"observation"`` (noise on the features, sin/cos included) or
        ``"state"`` (`jaxpole.plant.measure` of the true state, then the features).
    """

    step_uses_key = True

    def __init__(self, env: Environment, variance=PAPER_NOISE_VARIANCE,
                 space: str = "observation"):
        super().__init__(env)
        if space not in NOISE_SPACES:
            raise ValueError(
                f"ObservationNoise: space must be one of {NOISE_SPACES}, got {space!r}")
        self.space = space
        if space == "state":
            _check_features("ObservationNoise(space='state')", env)
            var = _variance("ObservationNoise", variance, 4)
            self.realism = Realism(noise_std=np.sqrt(var))
        else:
            var = _variance("ObservationNoise", variance, env.observation_size)
        self.std = np.sqrt(var)

    def _observe(self, key, obs, state):
        if self.space == "state":
            s = self.true_state(state)
            return features(measure(self.realism, s, key)).astype(obs.dtype)
        noise = jax.random.normal(key, obs.shape, obs.dtype)
        return obs + jnp.asarray(self.std, obs.dtype) * noise

    def reset_env(self, key, params):
        k_env, k_obs = jax.random.split(key)
        obs, state = self._env.reset_env(k_env, params)
        return self._observe(k_obs, obs, state), state

    def step_env(self, key, state, action, params):
        k_env, k_obs = jax.random.split(key)
        obs, state, reward, terminated, truncated, info = self._env.step_env(
            k_env, state, action, params)
        obs = self._observe(k_obs, obs, state)
        return obs, state, reward, terminated, truncated, info


@struct.dataclass
class FilteredState:
    """`FilteredObservation`'s state: the inner env's and the filter's after the
    last sensor sample."""

    env_state: object
    estimate: jax.Array  # (4,) x^ [x, x_dot, theta, theta_dot]
    covariance: jax.Array  # (4, 4) P
    on: jax.Array  # () bool: this episode observes x^ (else the exact features)


class FilteredObservation(Wrapper):
    """The policy sees the extended Kalman filter's estimate, as behind
    `jaxpole.controllers.make_filtered` in `jaxpole.evaluate`.

    Every ``sensor_period`` [s] (0.01; ``dt / sensor_period`` a whole number dividing
    ``substeps``) the true state (``info["substates"]``) is measured with Gaussian noise
    of ``variance`` (scalar or ``(4,)``, > 0; 0.01) and one filter sample runs on
    ``model`` (nominal) with the applied force (`jaxpole.controllers.observer.sample`;
    ``sigma_cart``, ``sigma_pole``, ``friction``, ``smoothing`` as `make_filtered`). The
    reset starts the filter at ``x^ = y``, ``P = R``. The observation is
    ``features(x^)`` (5,); a non-finite estimate terminates the episode
    (``info["nonfinite"]``; the filter keeps its last finite estimate). ``env``
    must observe the five features and report ``substates`` and ``force``.

    ``fraction`` (in [0, 1]; 1): the share of the episodes, drawn at each reset,
    that observe the estimate; the others observe the inner env's exact features
    (the filter runs in every episode)."""

    step_uses_key = True

    def __init__(self, env: Environment, variance=PAPER_NOISE_VARIANCE, *,
                 sensor_period: float = SAMPLE_PERIOD,
                 model: CartPoleParams | None = None,
                 sigma_cart: float = NOMINAL_MODEL["sigma_cart"],
                 sigma_pole: float = NOMINAL_MODEL["sigma_pole"],
                 friction: str = NOMINAL_MODEL["friction"],
                 smoothing: float = NOMINAL_MODEL["smoothing"],
                 fraction: float = 1.0):
        super().__init__(env)
        _check_features("FilteredObservation", env)
        self.fraction = _fraction("FilteredObservation", fraction)
        var = _variance("FilteredObservation", variance, 4)
        if not np.all(var > 0):
            raise ValueError(
                "FilteredObservation: the filter needs a variance > 0 on every "
                f"measured state, got {var.tolist()}")
        samples = env.dt / float(sensor_period)
        n = int(round(samples))
        if n < 1 or abs(samples - n) > 1e-9 or env.substeps % n:
            raise ValueError(
                f"FilteredObservation: sensor_period = {sensor_period!r} s must divide "
                f"dt = {env.dt} s into a whole number of samples that divides "
                f"substeps = {env.substeps}")
        check_friction_mode(friction)
        self.samples = n
        self.sensor_period = float(sensor_period)
        self.realism = Realism(noise_std=np.sqrt(var))
        self.model = nominal() if model is None else model
        self.sigma = (float(sigma_cart), float(sigma_pole))
        self.friction = friction
        self.smoothing = float(smoothing)

    def _covariances(self, dtype):
        q = acceleration_covariance(*self.sigma, self.sensor_period).astype(dtype)
        return q, measurement_covariance(self.realism).astype(dtype)

    def reset_env(self, key, params):
        k_env, k_obs = jax.random.split(key)
        k_on = jax.random.fold_in(key, 1)  # beside the two draws fraction 1 makes
        obs, state = self._env.reset_env(k_env, params)
        s0 = self._env.true_state(state)
        y0 = measure(self.realism, s0, k_obs).astype(s0.dtype)
        _, r = self._covariances(s0.dtype)
        on = jax.random.uniform(k_on, (), s0.dtype) < self.fraction
        return self._observe(on, y0, obs), FilteredState(
            env_state=state, estimate=y0, covariance=r, on=on)

    def _observe(self, on, estimate, exact):
        if self.fraction == 1.0:
            return features(estimate)
        return jnp.where(on, features(estimate).astype(exact.dtype), exact)

    def core_state(self, state: FilteredState):
        return self._env.core_state(state.env_state)

    def step_env(self, key, state: FilteredState, action, params):
        k_env, k_obs = jax.random.split(key)
        exact, env_state, reward, terminated, truncated, info = self._env.step_env(
            k_env, state.env_state, action, params)
        est, cov = state.estimate, state.covariance
        dtype = est.dtype
        q, r = self._covariances(dtype)
        model = jax.tree_util.tree_map(lambda v: jnp.asarray(v, dtype), self.model)
        force = info["force"].astype(dtype)
        stride = info["substates"].shape[0] // self.samples
        for j, k in enumerate(jax.random.split(k_obs, self.samples)):
            y = measure(self.realism, info["substates"][(j + 1) * stride - 1], k)
            est, cov = sample(model, est, cov, force, y.astype(dtype),
                              self.sensor_period, q, r, friction=self.friction,
                              smoothing=self.smoothing)
        bad = ~(jnp.all(jnp.isfinite(est)) & jnp.all(jnp.isfinite(cov)))
        est = jnp.where(bad, state.estimate, est)
        cov = jnp.where(bad, state.covariance, cov)
        bad = bad & state.on  # an episode that does not observe x^ goes on
        info = {**info, "nonfinite": info["nonfinite"] | bad}
        terminated = terminated | bad
        truncated = truncated & ~bad
        out = FilteredState(env_state=env_state, estimate=est, covariance=cov,
                            on=state.on)
        return (self._observe(state.on, est, exact), out, reward, terminated,
                truncated, info)


@struct.dataclass
class HistoryState:
    """`ObservationHistory`'s state: the inner env's and the last ``k`` frames."""

    env_state: object
    frames: jax.Array  # (k * obs,) newest first (`jaxpole.env.history`)


class ObservationHistory(Wrapper):
    """The last ``k`` observations, newest first, flattened to ``(k * obs,)``; a
    reset fills all ``k`` frames with the first observation."""

    def __init__(self, env: Environment, k: int):
        super().__init__(env)
        if not isinstance(k, int | np.integer) or isinstance(k, bool) or k < 1:
            raise ValueError(f"ObservationHistory: k must be an int >= 1, got {k!r}")
        self.k = int(k)
        self.observation_size = self.k * env.observation_size

    def reset_env(self, key, params):
        obs, state = self._env.reset_env(key, params)
        frames = fresh(obs, self.k)
        return frames, HistoryState(env_state=state, frames=frames)

    def core_state(self, state: HistoryState):
        return self._env.core_state(state.env_state)

    def step_env(self, key, state: HistoryState, action, params):
        obs, env_state, reward, terminated, truncated, info = self._env.step_env(
            key, state.env_state, action, params)
        frames = push(state.frames, obs, False, self.k)
        out = HistoryState(env_state=env_state, frames=frames)
        return frames, out, reward, terminated, truncated, info


@struct.dataclass
class HandoverState:
    """`Handover`'s state: the inner env's and its newest observation."""

    env_state: object
    obs: jax.Array


@struct.dataclass
class HandoverParams:
    """`Handover`'s params: the inner env's and the frozen balancer's weights.

    Fields the wrapper does not own read through to the inner params
    (``params.ranges``, ``params.base``, ``params.x0``, ``params.max_steps_in_episode``
    ...), and ``params.replace(...)`` routes them there too: ``env`` and ``weights``
    are replaced here, every other name in ``env``
    (``params.replace(x0=..., weights=w)``).

    Attributes:
      env: the inner environment's params (`EnvParams`, or another wrapper's).
      weights: the balancer's pytree (e.g. a flax actor's variables) passed to
        ``apply_fn(weights, obs)``; None for a plain ``force_fn(obs)``. Traced: one
        compiled program serves every balancer of the same structure and shapes.
    """

    env: object
    weights: object = None

    def __getattr__(self, name):
        if name.startswith("__") or name in _OWN_FIELDS:
            raise AttributeError(name)
        return getattr(self.env, name)


_OWN_FIELDS = ("env", "weights")


def _routed_replace(self, **changes):
    """``replace`` of `HandoverParams`: own fields here, the others in ``env``."""
    own = {k: changes.pop(k) for k in _OWN_FIELDS if k in changes}
    env = own.pop("env", self.env)
    if changes:
        env = env.replace(**changes)
    return dataclasses.replace(self, env=env, **own)


# flax's struct.dataclass installs its own ``replace``; this one routes
HandoverParams.replace = _routed_replace


class Handover(Wrapper):
    """A frozen balancer acts instead of the agent near the top (Sec. 4.2.2's
    switch, 0.17 rad).

    While ``|theta|`` of the newest observation (``atan2`` of its entries 2 and 3) is
    below ``threshold`` [rad] (static, > 0), the force [N] is ``apply_fn(params.weights,
    obs)`` (``obs`` the inner env's observation, e.g. a history), else the agent's
    action; ``info["handed_over"]`` says which acted. The weights (``weights``: the
    default ``params.weights``) live in the params (`HandoverParams`): traced, swapped
    with ``params.replace(weights=other)`` or vmapped over a stack. With
    ``weights=None``, ``apply_fn`` is a plain ``force_fn(obs)``; either returns shape
    ``()`` or ``(1,)``."""

    def __init__(self, env: Environment, apply_fn: Callable, weights=None, *,
                 threshold: float = SWITCH_ANGLE):
        super().__init__(env)
        if not callable(apply_fn):
            raise TypeError(f"Handover: apply_fn must be callable, got {apply_fn!r}")
        threshold = float(threshold)
        if not (np.isfinite(threshold) and threshold > 0):
            raise ValueError(
                f"Handover: threshold must be a finite angle > 0 [rad], got "
                f"{threshold!r}")
        self.apply_fn = apply_fn
        self.weights = weights
        self.threshold = threshold

    @property
    def default_params(self) -> HandoverParams:
        return HandoverParams(env=self._env.default_params, weights=self.weights)

    def _check_params(self, params):
        if not isinstance(params, HandoverParams):
            raise TypeError(
                "Handover: params must be HandoverParams (the wrapper's "
                f"default_params, holding the inner params), got "
                f"{type(params).__name__}")
        if (self.weights is None) != (params.weights is None):
            raise ValueError(
                "Handover: params.weights must be None exactly when the wrapper was "
                f"built with weights=None (a force_fn(obs)); got weights "
                f"{'None' if params.weights is None else 'set'} for a wrapper built "
                f"with weights {'None' if self.weights is None else 'set'}")

    def force(self, obs, params: HandoverParams) -> jax.Array:
        """The balancer's force [N] on observation ``obs`` with ``params.weights``."""
        self._check_params(params)
        if self.weights is None:
            return check_action(self.apply_fn(obs))
        return check_action(self.apply_fn(params.weights, obs))

    def handed_over(self, obs) -> jax.Array:
        """Whether the balancer acts on observation ``obs`` (bool)."""
        return jnp.abs(jnp.arctan2(obs[2], obs[3])) < self.threshold

    def reset_env(self, key, params: HandoverParams):
        self._check_params(params)
        obs, state = self._env.reset_env(key, params.env)
        return obs, HandoverState(env_state=state, obs=obs)

    def core_state(self, state: HandoverState):
        return self._env.core_state(state.env_state)

    def step_env(self, key, state: HandoverState, action, params: HandoverParams):
        action = check_action(action)
        handed = self.handed_over(state.obs)
        balancer = self.force(state.obs, params)
        dtype = jnp.result_type(state.obs)
        force = jnp.where(handed, balancer.astype(dtype), action.astype(dtype))
        obs, env_state, reward, terminated, truncated, info = self._env.step_env(
            key, state.env_state, force, params.env)
        info = {**info, "handed_over": handed}
        out = HandoverState(env_state=env_state, obs=obs)
        return obs, out, reward, terminated, truncated, info
