"""The RL view of the cart-pole: observations, rewards (Eq. 40, 41), termination,
resets.

A functional, gymnax-like environment (Sec. 4.2.1, 4.3, 5.3.1 of the paper):

    obs, state = reset(key, env_params)
    obs, state, reward, terminated, truncated, info = step(key, state, action, p)

written for one environment; vmap over keys/states for N parallel ones. `EnvParams` is
a pytree: ranges, noise levels, step and penalties are traced leaves; the task, the
episode length, the sub-step count, the noise space and the crash-penalty rule are
static.

* Observation ``[x, x_dot, sin(theta), cos(theta), theta_dot]`` plus zero-mean Gaussian
  sensor noise (Sec. 4.3, variance 0.01 by default). ``noise_space="observation"``
  (default) adds ``noise_std`` (5,) to the five features; ``noise_space="state"`` adds
  ``noise_std[[0, 1, 2, 4]]`` to ``[x, x_dot, theta, theta_dot]`` *before* sin/cos,
  which is what a controller fed by `jaxpole.plant.measure` sees.
  ``noise_space="ekf"`` measures ``[x, x_dot, theta, theta_dot]`` like ``"state"``
  every ``dt / SENSOR_SAMPLES`` (0.01 s) and observes the features of the extended
  Kalman filter's estimate instead (`jaxpole.controllers.observer`, (F1)-(F6), the
  nominal plant and `NOMINAL_MODEL`'s settings): exactly what the composite sees
  behind `jaxpole.controllers.make_filtered` in `jaxpole.evaluate`, so a policy can be
  trained on the estimate's correlated errors. The filter starts at the first
  measurement (``filter_start="measurement"``, as in the evaluation) or at the true
  state (``"state"``, a proxy for a filter that has already converged, e.g. at a
  hand-over to the balancer); ``P = R`` either way.
* Action: force [N], clipped to ``[-force_limit, force_limit]`` (6 N), held for
  ``dt = 0.02`` s, integrated by `jaxpole.integrate.step` (RK4, ``substeps``, exact
  stick-slip friction).
* Rewards on the state after the step, angle wrapped to (-pi, pi]:
  swing-up Eq. (40) ``-0.1 (10 th^2 + x^2 + 0.05 th_d^2) - 1000 eta_1``,
  ``eta_1 = |x| > L``; balance Eq. (41)
  ``-0.1 (5 th^2 + x^2 + 0.05 th_d^2) - 200 eta_2``,
  ``eta_2 = |th| > 0.35`` (the balance task also terminates at ``|x| > L``, with the
  same
  -200; the paper is silent on the rail there).
* Crash rule (static ``crash_penalty``): ``"paper"`` is the penalty above, once.
  ``"remaining"`` adds the worst-case return of the rest of the episode,
  ``-0.1 (w pi^2 + x_weight L^2)`` per remaining step (``w`` = 10 or 5), so that
  ending an episode early is never cheaper than hanging for the rest of it (with
  Eq. 40 alone, crashing at once, -1000, beats hanging for 10 s, about -4935).
* Episodes end at termination (rail, or angle for balance: no bootstrapping) or after
  ``max_steps`` (truncation: bootstrap). On either, the environment resets itself; the
  observation of the final state is in ``info["final_obs"]``.
* Each reset draws a plant from ``ranges`` (Table 3) and an initial state uniformly from
  the ranges of Sec. 5.3.1 (swing-up: hanging pole, x0 in (-0.03, 0.03), v0 in
  (-0.2, 0.2); balance also theta0 in (-0.17, 0.17), theta_dot0 in (-4, 4)).
  `plant_features` maps that plant onto [-1, 1] per randomised parameter, for an
  asymmetric critic (privileged information the policy never sees).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from jaxpole.controllers.observer import (
    NOMINAL_MODEL,
    acceleration_covariance,
    predict,
    update,
)
from jaxpole.dynamics import pseudo_energy, wrap_angle
from jaxpole.integrate import step as integrate_step
from jaxpole.params import (
    CartPoleParams,
    ParamRanges,
    nominal,
    sample_params,
    table3_ranges,
)

TASKS = ("swingup", "balance")
CRASH_PENALTIES = ("paper", "remaining")
NOISE_SPACES = ("observation", "state", "ekf")
FILTER_STARTS = ("measurement", "state")
# noise_space="ekf": sensor samples (filter updates) per control step, 0.01 s at
# h = 0.02 s like `jaxpole.evaluate`'s simulation step
SENSOR_SAMPLES = 2
# the measured states [x, x_dot, theta, theta_dot] among the five features
_MEASURED = np.array([0, 1, 2, 4])
OBS_SIZE = 5
# Near-top starts of ``top_start_fraction`` of the episodes: theta0, theta_dot0 ranges.
TOP_START = ((-0.17, 0.17), (-1.0, 1.0))
# Eq. (40)/(41): (angle weight, terminal penalty)
_REWARD = {"swingup": (10.0, 1000.0), "balance": (5.0, 200.0)}


@struct.dataclass
class EnvParams:
    """Settings of the environment (a pytree; see the module docstring).

    Attributes:
      ranges: `ParamRanges` sampled at every reset (Table 3 by default).
      base: the plant supplying the fields not randomised (rail L, force bound).
      noise_std: ``(5,)`` sensor-noise standard deviations (default sqrt(0.01) = 0.1).
      x0, v0, theta0, theta_dot0: ``(2,)`` uniform initial-state ranges [m, m/s, rad,
        rad/s]; theta measured from upright (pi = hanging).
      dt: control step h [s] (0.02).
      theta_limit: balance termination angle [rad] (0.35).
      x_weight, x_dot_weight: weights of ``x^2`` and ``x_dot^2`` inside the
        ``-0.1 (...)`` of Eq. (40)/(41): 1 and 0 in the paper (an option: a larger
        ``x`` weight keeps a balancing cart from drifting into the rail over 20 s).
      energy_weight: weight ``w_E`` of an optional shaping term
        ``-0.1 w_E (E_p / (m g l))^2`` with E_p the pseudo-energy of Eq. (28) of the
        episode's plant (0 upright at rest, -2 hanging): 0 in the paper; > 0 makes
        the swing-up agent pump exactly the upright energy, so it arrives slowly
        instead of spinning the pole through the top.
      top_start_fraction: probability that an episode starts near the top instead,
        theta0 in (-0.17, 0.17) rad and theta_dot0 in (-1, 1) rad/s (`TOP_START`;
        x0, v0 as configured): 0 in the paper. It gives a swing-up agent enough
        experience of holding the pole up.
      start_states: optional ``(K, 4)`` bank of initial states
        ``[x, x_dot, theta, theta_dot]`` (e.g. where a swing-up agent hands the pole
        over, `jaxpole.rl.arrivals`); None (default) uses the ranges only.
      start_states_fraction: probability that an episode starts from a state drawn
        uniformly from ``start_states`` instead of the ranges.
      filter_model, filter_q, filter_r: with ``noise_space="ekf"``, the filter's
        model plant (nominal), its ``(4, 4)`` Q per sensor sample and R (the
        measured states' noise variances); None otherwise.
      task, max_steps, substeps, noise_space, crash_penalty, randomise,
        filter_start: static.
    """

    ranges: ParamRanges
    base: CartPoleParams
    noise_std: jax.Array
    x0: jax.Array
    v0: jax.Array
    theta0: jax.Array
    theta_dot0: jax.Array
    dt: jax.Array
    theta_limit: jax.Array
    x_weight: jax.Array = 1.0
    x_dot_weight: jax.Array = 0.0
    energy_weight: jax.Array = 0.0
    top_start_fraction: jax.Array = 0.0
    start_states: jax.Array | None = None
    start_states_fraction: jax.Array = 0.0
    filter_model: CartPoleParams | None = None
    filter_q: jax.Array | None = None
    filter_r: jax.Array | None = None
    task: str = struct.field(pytree_node=False, default="swingup")
    max_steps: int = struct.field(pytree_node=False, default=500)
    substeps: int = struct.field(pytree_node=False, default=2)
    noise_space: str = struct.field(pytree_node=False, default="observation")
    crash_penalty: str = struct.field(pytree_node=False, default="paper")
    randomise: bool = struct.field(pytree_node=False, default=True)
    filter_start: str = struct.field(pytree_node=False, default="measurement")


@struct.dataclass
class FilterEstimate:
    """The extended Kalman filter of ``noise_space="ekf"`` after the last sample."""

    estimate: jax.Array  # (4,) x^ [x, x_dot, theta, theta_dot]
    covariance: jax.Array  # (4, 4) P


@struct.dataclass
class EnvState:
    """One environment: true plant state, its plant, time step and running return
    (and, with ``noise_space="ekf"``, the filter)."""

    state: jax.Array  # (4,) [x, x_dot, theta, theta_dot]
    plant: CartPoleParams
    t: jax.Array  # int32 steps taken in the episode
    ep_return: jax.Array  # return so far [reward units]
    filter: FilterEstimate | None = None


def make_env_params(
    task: str = "swingup",
    *,
    noise_variance=0.01,
    ranges: ParamRanges | None = None,
    base: CartPoleParams | None = None,
    episode_seconds: float = 10.0,
    dt: float = 0.02,
    substeps: int = 2,
    noise_space: str = "observation",
    crash_penalty: str = "paper",
    randomise: bool = True,
    theta0=None,
    theta_dot0=None,
    x0=None,
    v0=None,
    x_weight: float = 1.0,
    x_dot_weight: float = 0.0,
    energy_weight: float = 0.0,
    top_start_fraction: float = 0.0,
    start_states=None,
    start_states_fraction: float = 0.0,
    filter_start: str = "measurement",
) -> EnvParams:
    """Build `EnvParams` for the ``"swingup"`` or ``"balance"`` agent (Sec. 4.2.2).

    ``noise_variance`` is a scalar or ``(5,)`` (per observation component).
    ``x0, v0, theta0, theta_dot0``: ``(lo, hi)`` initial-state ranges [m, m/s, rad,
    rad/s]; ``None`` gives Sec. 5.3.1's (x0 (-0.03, 0.03), v0 (-0.2, 0.2); swing-up
    theta0 = pi, theta_dot0 = 0; balance (-0.17, 0.17) and (-4, 4)). Raises
    ``start_states`` ``(K, 4)`` and ``start_states_fraction`` in [0, 1]: see
    `EnvParams`. ``noise_space="ekf"`` needs a variance > 0 on every measured state
    (``noise_variance`` components 0, 1, 2, 4: the filter's R) and ``substeps`` a
    multiple of `SENSOR_SAMPLES`; ``filter_start`` is ``"measurement"`` or
    ``"state"``. Raises ``ValueError`` on unknown names or invalid values, before any
    tracing.
    """
    if task not in TASKS:
        raise ValueError(f"task must be one of {TASKS}, got {task!r}")
    if noise_space not in NOISE_SPACES:
        raise ValueError(
            f"noise_space must be one of {NOISE_SPACES}, got {noise_space!r}"
        )
    if crash_penalty not in CRASH_PENALTIES:
        raise ValueError(
            f"crash_penalty must be one of {CRASH_PENALTIES}, got {crash_penalty!r}"
        )
    if filter_start not in FILTER_STARTS:
        raise ValueError(
            f"filter_start must be one of {FILTER_STARTS}, got {filter_start!r}"
        )
    var = np.broadcast_to(np.asarray(noise_variance, dtype=float), (OBS_SIZE,))
    if not np.all(np.isfinite(var)) or np.any(var < 0):
        raise ValueError(
            f"noise_variance = {var.tolist()} is invalid: must be finite and >= 0"
        )
    filter_fields = {}
    if noise_space == "ekf":
        if not np.all(var[_MEASURED] > 0):
            raise ValueError(
                "noise_space='ekf' needs a noise variance > 0 on every measured "
                "state (components 0, 1, 2, 4 of noise_variance, the filter's R), got "
                f"{var.tolist()}"
            )
        if substeps < SENSOR_SAMPLES or substeps % SENSOR_SAMPLES:
            raise ValueError(
                f"noise_space='ekf' measures {SENSOR_SAMPLES} times per step: substeps "
                f"must be a multiple of {SENSOR_SAMPLES}, got {substeps!r}"
            )
        filter_fields = dict(
            filter_model=jax.tree_util.tree_map(
                lambda v: jnp.asarray(v, jnp.float32), nominal()
            ),
            filter_q=acceleration_covariance(
                NOMINAL_MODEL["sigma_cart"],
                NOMINAL_MODEL["sigma_pole"],
                dt / SENSOR_SAMPLES,
            ).astype(jnp.float32),
            filter_r=jnp.diag(jnp.asarray(var[_MEASURED], jnp.float32)),
        )
    for name, v in (
        ("x_weight", x_weight),
        ("x_dot_weight", x_dot_weight),
        ("energy_weight", energy_weight),
    ):
        if not (np.isfinite(v) and v >= 0):
            raise ValueError(f"{name} must be a finite value >= 0, got {v!r}")
    if not (np.isfinite(top_start_fraction) and 0 <= top_start_fraction <= 1):
        raise ValueError(
            f"top_start_fraction must lie in [0, 1], got {top_start_fraction!r}"
        )
    if not (np.isfinite(start_states_fraction) and 0 <= start_states_fraction <= 1):
        raise ValueError(
            "start_states_fraction must lie in [0, 1], got "
            f"{start_states_fraction!r}"
        )
    if start_states is not None:
        bank = np.asarray(start_states, dtype=float)
        if bank.ndim != 2 or bank.shape[0] < 1 or bank.shape[1] != 4:
            raise ValueError(
                "start_states must have shape (K, 4) with K >= 1 "
                f"([x, x_dot, theta, theta_dot] per row), got shape {bank.shape}"
            )
        if not np.all(np.isfinite(bank)):
            raise ValueError("start_states holds non-finite values")
    if not (dt > 0 and np.isfinite(dt)):
        raise ValueError(f"dt must be a finite value > 0 [s], got {dt!r}")
    max_steps = int(round(episode_seconds / dt))
    if max_steps < 1:
        raise ValueError(
            f"episode_seconds = {episode_seconds!r} gives {max_steps} steps of {dt} s; "
            "need at least 1"
        )
    if theta0 is None:
        theta0 = (np.pi, np.pi) if task == "swingup" else (-0.17, 0.17)
    if theta_dot0 is None:
        theta_dot0 = (0.0, 0.0) if task == "swingup" else (-4.0, 4.0)
    f32 = lambda v: jnp.asarray(v, dtype=jnp.float32)  # noqa: E731
    return EnvParams(
        ranges=ranges if ranges is not None else table3_ranges(),
        base=base if base is not None else CartPoleParams(),
        noise_std=f32(np.sqrt(var)),
        x0=f32((-0.03, 0.03) if x0 is None else x0),
        v0=f32((-0.2, 0.2) if v0 is None else v0),
        theta0=f32(theta0),
        theta_dot0=f32(theta_dot0),
        dt=f32(dt),
        theta_limit=f32(0.35),
        x_weight=f32(x_weight),
        x_dot_weight=f32(x_dot_weight),
        energy_weight=f32(energy_weight),
        top_start_fraction=f32(top_start_fraction),
        start_states=None if start_states is None else f32(start_states),
        start_states_fraction=f32(start_states_fraction),
        task=task,
        max_steps=max_steps,
        substeps=int(substeps),
        noise_space=noise_space,
        crash_penalty=crash_penalty,
        randomise=bool(randomise),
        filter_start=filter_start,
        **filter_fields,
    )


def features(state: jax.Array) -> jax.Array:
    """``[x, x_dot, theta, theta_dot]`` -> ``[x, x_dot, sin th, cos th, th_dot]``."""
    return jnp.stack(
        [
            state[..., 0],
            state[..., 1],
            jnp.sin(state[..., 2]),
            jnp.cos(state[..., 2]),
            state[..., 3],
        ],
        axis=-1,
    )


def plant_features(plant: CartPoleParams, ranges: ParamRanges) -> jax.Array:
    """The randomised parameters of ``plant`` mapped linearly onto [-1, 1] over
    ``ranges``: ``2 (v - lo) / (hi - lo) - 1`` per field of ``ranges.bounds``, in
    its (sorted) order; shape ``batch + (F,)``. A field with ``lo == hi`` gives 0.

    Privileged information for an asymmetric critic
    (``TrainConfig.privileged_critic``): the critic may know the plant, the actor
    never does.
    """
    cols = []
    for name, (lo, hi) in ranges.bounds.items():
        v = jnp.asarray(getattr(plant, name), jnp.float32)
        width = jnp.asarray(hi, jnp.float32) - jnp.asarray(lo, jnp.float32)
        safe = jnp.where(width > 0, width, 1.0)
        cols.append(jnp.where(width > 0, 2.0 * (v - lo) / safe - 1.0, 0.0))
    return jnp.stack(cols, axis=-1)


def measure(key: jax.Array, state: jax.Array, p: EnvParams) -> jax.Array:
    """Noisy measurement ``(4,)`` of the true state ``(4,)``: ``noise_std`` of the
    measured components added to ``[x, x_dot, theta, theta_dot]``."""
    std4 = p.noise_std[_MEASURED]
    return state + std4 * jax.random.normal(key, (4,), state.dtype)


def observe(key: jax.Array, state: jax.Array, p: EnvParams) -> jax.Array:
    """Noisy observation ``(5,)`` of the true state ``(4,)`` (``"observation"`` or
    ``"state"`` noise; with ``"ekf"`` the observation is the filter's, `step`)."""
    if p.noise_space in ("state", "ekf"):
        return features(measure(key, state, p))
    return features(state) + p.noise_std * jax.random.normal(
        key, (OBS_SIZE,), state.dtype
    )


def _uniform(key, bounds):
    return jax.random.uniform(key, (), minval=bounds[0], maxval=bounds[1])


def reset(key: jax.Array, p: EnvParams) -> tuple[jax.Array, EnvState]:
    """New episode: a plant from ``p.ranges`` and an initial state (Sec. 5.3.1)."""
    kp, kx, kv, kt, kw, ko = jax.random.split(key, 6)
    if p.randomise:
        plant = sample_params(kp, p.ranges, None, p.base)
    else:
        plant = jax.tree_util.tree_map(lambda v: jnp.asarray(v, jnp.float32), p.base)
    theta, theta_dot = _uniform(kt, p.theta0), _uniform(kw, p.theta_dot0)
    # A fraction of episodes starts near the top (keys folded in, so that with
    # fraction 0 every other draw is the same as without the option).
    top = jax.random.uniform(jax.random.fold_in(key, 1)) < p.top_start_fraction
    theta = jnp.where(top, _uniform(jax.random.fold_in(key, 2), TOP_START[0]), theta)
    theta_dot = jnp.where(
        top, _uniform(jax.random.fold_in(key, 3), TOP_START[1]), theta_dot
    )
    s0 = jnp.stack([_uniform(kx, p.x0), _uniform(kv, p.v0), theta, theta_dot])
    if p.start_states is not None:
        u = jax.random.uniform(jax.random.fold_in(key, 4))
        banked = u < p.start_states_fraction
        row = jax.random.randint(
            jax.random.fold_in(key, 5), (), 0, p.start_states.shape[0]
        )
        s0 = jnp.where(banked, p.start_states[row].astype(s0.dtype), s0)
    filt = None
    if p.noise_space == "ekf":  # (F1)-(F6) start: x^ = y (or the true state), P = R
        start = measure(ko, s0, p) if p.filter_start == "measurement" else s0
        filt = FilterEstimate(estimate=start, covariance=p.filter_r.astype(s0.dtype))
    st = EnvState(
        state=s0,
        plant=plant,
        t=jnp.zeros((), jnp.int32),
        ep_return=jnp.zeros((), s0.dtype),
        filter=filt,
    )
    obs = features(filt.estimate) if filt is not None else observe(ko, s0, p)
    return obs, st


def _filtered_advance(key, st: EnvState, force, p: EnvParams):
    """One control step of ``noise_space="ekf"``: `SENSOR_SAMPLES` times, integrate
    ``dt / SENSOR_SAMPLES`` with the force held, measure, and run (F1)-(F6) on the
    nominal model with that force. Returns ``(state (4,), FilterEstimate)``."""
    h = p.dt / SENSOR_SAMPLES
    state, filt = st.state, st.filter
    est, cov = filt.estimate, filt.covariance
    for k in jax.random.split(key, SENSOR_SAMPLES):
        state = integrate_step(
            st.plant,
            state,
            force,
            h,
            method="rk4",
            substeps=p.substeps // SENSOR_SAMPLES,
            friction="exact",
        )
        prior, prior_cov = predict(
            p.filter_model,
            est,
            cov,
            force,
            h,
            p.filter_q,
            friction=NOMINAL_MODEL["friction"],
            smoothing=NOMINAL_MODEL["smoothing"],
        )
        est, cov = update(prior, prior_cov, measure(k, state, p), p.filter_r)
    return state, FilterEstimate(estimate=est, covariance=cov)


def reward_and_termination(state: jax.Array, t_next, p: EnvParams, plant=None):
    """Reward of Eq. (40)/(41) on the post-step ``state`` and the termination flag.

    ``t_next`` is the episode step count after this step (for ``"remaining"``);
    ``plant`` (the episode's `CartPoleParams`) is needed for the optional energy term
    (``p.energy_weight``; without ``plant`` the term is left out).
    """
    w, penalty = _REWARD[p.task]
    x, th, thd = state[0], wrap_angle(state[2]), state[3]
    limit = p.base.rail_half_length
    shaped = -0.1 * (
        w * th**2 + p.x_weight * x**2 + p.x_dot_weight * state[1] ** 2
        + 0.05 * thd**2
    )
    if plant is not None:
        mgl = plant.pole_mass * plant.gravity * plant.pole_com
        e = pseudo_energy(plant, state) / mgl
        shaped = shaped - 0.1 * p.energy_weight * e**2
    terminated = jnp.abs(x) > limit
    if p.task == "balance":
        terminated = terminated | (jnp.abs(th) > p.theta_limit)
    cost = penalty
    if p.crash_penalty == "remaining":
        worst = w * np.pi**2 + p.x_weight * limit**2
        cost = penalty + 0.1 * worst * (p.max_steps - t_next)
    return shaped - jnp.where(terminated, cost, 0.0), terminated


def step(key: jax.Array, st: EnvState, action, p: EnvParams):
    """Advance one environment by ``p.dt`` with force ``action`` [N] (clipped).

    Returns ``(obs, state, reward, terminated, truncated, info)``; after an episode ends
    (either flag) ``obs``/``state`` are those of the automatically reset episode, and
    ``info`` holds ``final_obs`` (observation of the last state, to bootstrap from on
    truncation), ``episode_return``, ``episode_length``, ``success`` (episode ran to
    the time limit and, for swing-up, ended with ``|theta| < 0.1`` rad) and
    ``final_state``. Non-finite states terminate (``info["nonfinite"]``).
    """
    k_obs, k_reset = jax.random.split(key)
    limit = st.plant.force_limit
    force = jnp.clip(jnp.asarray(action, st.state.dtype).reshape(()), -limit, limit)
    filt = None
    if p.noise_space == "ekf":
        new, filt = _filtered_advance(k_obs, st, force, p)
        nonfinite = ~(jnp.all(jnp.isfinite(new)) & jnp.all(jnp.isfinite(filt.estimate)))
        filt = jax.tree_util.tree_map(
            lambda a, b: jnp.where(nonfinite, a, b), st.filter, filt
        )
    else:
        new = integrate_step(
            st.plant,
            st.state,
            force,
            p.dt,
            method="rk4",
            substeps=p.substeps,
            friction="exact",
        )
        nonfinite = ~jnp.all(jnp.isfinite(new))
    new = jnp.where(nonfinite, st.state, new)
    t_next = st.t + 1
    reward, terminated = reward_and_termination(new, t_next, p, st.plant)
    terminated = terminated | nonfinite
    truncated = (t_next >= p.max_steps) & ~terminated
    done = terminated | truncated
    final_obs = features(filt.estimate) if filt is not None else observe(k_obs, new, p)
    ep_return = st.ep_return + reward
    upright = jnp.abs(wrap_angle(new[2])) < 0.1
    success = truncated & (upright if p.task == "swingup" else True)
    obs_reset, st_reset = reset(k_reset, p)
    cont = EnvState(
        state=new, plant=st.plant, t=t_next, ep_return=ep_return, filter=filt
    )
    out_state = jax.tree_util.tree_map(
        lambda a, b: jnp.where(done, a, b), st_reset, cont
    )
    obs = jnp.where(done, obs_reset, final_obs)
    info = dict(
        final_obs=final_obs,
        episode_return=ep_return,
        episode_length=t_next,
        success=success,
        final_state=new,
        nonfinite=nonfinite,
    )
    return obs, out_state, reward, terminated, truncated, info


def make_env(p: EnvParams):
    """``(reset, step)`` closed over ``p`` and vmapped over a leading env axis N.

    ``reset(keys (N,)) -> (obs (N,5), state)``;
    ``step(keys (N,), state, actions (N,)) -> ...`` with ``(N,)`` flags.
    """
    v_reset = jax.vmap(reset, in_axes=(0, None))
    v_step = jax.vmap(step, in_axes=(0, 0, 0, None))
    return (lambda keys: v_reset(keys, p)), (lambda keys, s, a: v_step(keys, s, a, p))
