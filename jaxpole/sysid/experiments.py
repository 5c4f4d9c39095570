"""Simulated identification experiments: the paper's pushes and an excited swing.

Both run jaxpole's simulator (`jaxpole.simulate`, RK4, exact stick-slip friction) at the
identification step h = 0.01 s and record what an experimenter would: the sampled
states as the sensors give them (`Sensing`: encoder quantisation, Gaussian noise,
velocities by finite differences of the measured positions) and the applied force.
Every function is written for one plant and one key; vmap over plants and keys.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
from flax import struct

from jaxpole.controller import Controller
from jaxpole.params import CartPoleParams
from jaxpole.plant import SAMPLE_PERIOD, Realism, quantise
from jaxpole.simulate import simulate

PAPER_PUSH_FORCES = (3.0, 3.6, 4.2, 4.8, 5.4, 6.0)  # [N], six pushes of 3-6 N


@struct.dataclass
class Sensing:
    """How the rig measures the state (all traced leaves).

    Attributes:
      quantum: ``(2,)`` encoder resolution of ``[x, theta]`` [m, rad] (0 = none).
      noise_std: ``(2,)`` std of Gaussian noise on ``[x, theta]`` [m, rad], added after
        quantisation.
      finite_difference: static; True gives velocities as backward differences of the
        measured positions (as the rig does), False records the true velocities (plus
        ``velocity_noise_std``).
      velocity_noise_std: ``(2,)`` std of noise on recorded true velocities.
    """

    quantum: jax.Array = struct.field(default_factory=lambda: jnp.zeros(2))
    noise_std: jax.Array = struct.field(default_factory=lambda: jnp.zeros(2))
    velocity_noise_std: jax.Array = struct.field(default_factory=lambda: jnp.zeros(2))
    finite_difference: bool = struct.field(pytree_node=False, default=False)


def clean_sensing() -> Sensing:
    """Exact states (no quantisation, no noise, true velocities)."""
    return Sensing()


def realistic_sensing(position_noise=5e-5, angle_noise=5e-4) -> Sensing:
    """A realistic rig: the complexpendulum encoders (5.74e-5 m, 2 pi/4096 rad),
    Gaussian noise of about one encoder count (default 0.05 mm, 0.5 mrad) and
    backward-difference velocities (which lag by h/2 and are noisy: identify such data
    with ``identify_inertial(..., differentiate=True)``)."""
    return Sensing(quantum=jnp.array([5.7373046875e-05, 0.0015339807878856412]),
                   noise_std=jnp.array([position_noise, angle_noise]),
                   finite_difference=True)


def sense(sensing: Sensing, states, dt, key):
    """Measured ``(N, 4)`` states from true ``(N, 4)`` states sampled every ``dt``.

    Positions: quantised, then noisy. Velocities: backward differences of the measured
    positions (the first sample's velocity is 0, the experiment starts at rest) when
    ``sensing.finite_difference``, else the true ones plus noise.
    """
    k1, k2 = jax.random.split(key)
    pos = states[:, jnp.array([0, 2])]
    pos = quantise(pos, sensing.quantum)
    pos = pos + sensing.noise_std * jax.random.normal(k1, pos.shape, pos.dtype)
    if sensing.finite_difference:
        vel = jnp.concatenate([jnp.zeros((1, 2), pos.dtype),
                               jnp.diff(pos, axis=0) / dt])
    else:
        vel = states[:, jnp.array([1, 3])]
        vel = vel + sensing.velocity_noise_std * jax.random.normal(
            k2, vel.shape, vel.dtype)
    return jnp.stack([pos[:, 0], vel[:, 0], pos[:, 1], vel[:, 1]], axis=1)


@struct.dataclass
class PushData:
    """Simulated pushes, padded: P pushes of up to N samples.

    Attributes:
      t: ``(P, N)`` [s]; x, theta: ``(P, N)`` measured [m, rad]; force: ``(P,)`` [N];
      mask: ``(P, N)`` 1 while the push is valid (before the cart reaches the rail end);
      states: ``(P, N, 4)`` true states.
    """

    t: jax.Array
    x: jax.Array
    theta: jax.Array
    force: jax.Array
    mask: jax.Array
    states: jax.Array

    def as_pushes(self, with_theta=True):
        """The pushes as a list of ``(t, x, force[, theta])`` NumPy tuples (masked)."""
        import numpy as np

        out = []
        for i in range(self.t.shape[0]):
            m = np.asarray(self.mask[i]) > 0
            item = (np.asarray(self.t[i])[m], np.asarray(self.x[i])[m],
                    float(self.force[i]))
            if with_theta:
                item = item + (np.asarray(self.theta[i])[m],)
            out.append(item)
        return out


def _constant_force_controller():
    def init(data, key):
        del data, key
        return ()

    def act(data, cs, obs, key):
        del key
        return data + 0.0 * obs[0], cs

    return init, act


def push_experiment(params: CartPoleParams, forces, key, *, n_steps: int = 150,
                    dt: float = SAMPLE_PERIOD, start=None, travel=None,
                    sensing: Sensing | None = None, substeps: int = 1) -> PushData:
    """The paper's friction experiment (Sec. 2.2): constant-force pushes from rest.

    Each push starts at rest at ``start`` (default ``-rail_half_length``) with the pole
    hanging still (theta = pi) and lasts until the cart has travelled ``travel``
    (default the whole rail, ``2 L``) or ``n_steps`` steps (static). Samples after the
    rail end are masked out, as a finite rail truncates a real push.

    Args:
      params: one plant. forces: ``(P,)`` push forces [N] (default
        `PAPER_PUSH_FORCES`). key: PRNG key for the sensor noise.
      sensing: `Sensing` (default clean).
    Returns:
      `PushData`. Jittable (n_steps, substeps static); vmap over plants/keys.
    """
    forces = jnp.asarray(forces, dtype=jnp.result_type(float))
    sensing = sensing if sensing is not None else clean_sensing()
    L = params.rail_half_length
    start = -L if start is None else start
    travel = 2.0 * L if travel is None else travel
    init, act = _constant_force_controller()

    def one(force, k):
        ctrl = Controller(data=force, init_fn=init, act_fn=act, name="push")
        state0 = jnp.stack([jnp.asarray(start, forces.dtype), 0.0, jnp.pi, 0.0])
        roll = simulate(params, ctrl, state0, k, n_steps=n_steps, dt=dt,
                        substeps=substeps)
        states = roll.states
        meas = sense(sensing, states, dt, jax.random.fold_in(k, 1))
        moved = jnp.abs(states[:, 0] - states[0, 0])
        inside = jnp.cumprod(moved <= travel) > 0
        t = dt * jnp.arange(n_steps + 1, dtype=forces.dtype)
        return t, meas[:, 0], meas[:, 2], inside.astype(forces.dtype), states

    keys = jax.random.split(key, forces.shape[0])
    t, x, th, mask, states = jax.vmap(one)(forces, keys)
    return PushData(t=t, x=x, theta=th, force=forces, mask=mask, states=states)


@struct.dataclass
class SwingData:
    """A simulated swing for inertial identification (Sec. 2.3), N samples.

    Attributes:
      t: ``(N,)`` [s]; measured: ``(N, 4)`` measured ``[x, x_d, theta, theta_d]``;
      force: ``(N,)`` applied force [N] held over ``[t_k, t_{k+1})`` (the last one
        repeats); excitation: ``(N,)`` the excitation u [N] (the net force when the
        friction compensation is exact); states: ``(N, 4)`` true states.
      coulomb, viscous: the friction model the compensation used [N, N s/m].
    """

    t: jax.Array
    measured: jax.Array
    force: jax.Array
    excitation: jax.Array
    states: jax.Array
    coulomb: jax.Array
    viscous: jax.Array


def _swing_controller():
    def init(data, key):
        del data, key
        return jnp.zeros((), jnp.int32)

    def act(data, i, obs, key):
        del key
        amp, omega, dt, fc, k = data
        u = amp * jnp.cos(omega * dt * i)
        v = obs[1]
        direction = jnp.where(jnp.abs(v) > 1e-9, jnp.sign(v), jnp.sign(u))
        return u + fc * direction + k * v, i + 1

    return init, act


def swing_experiment(params: CartPoleParams, key, *, n_samples: int = 200,
                     dt: float = SAMPLE_PERIOD, amplitude=1.0, frequency=None,
                     coulomb=None,
                     viscous=None, theta0=jnp.pi, sensing: Sensing | None = None,
                     substeps: int = 1, friction: str = "exact") -> SwingData:
    """A swing excited by a small force for ``(n_samples-1) dt`` s (default 2 s).

    The pole starts hanging at rest; the cart is driven by ``u = amplitude cos(w t)``
    [N] near the pendulum's natural frequency ``w = sqrt(mgl/(J+ml^2))`` (default),
    plus a friction feed-forward ``F_c sign(x_d) + k x_d`` (sign of u at rest) with the
    given ``coulomb``/``viscous`` (default: the plant's own, i.e. friction identified
    first), so that the cart slides freely instead of sticking.

    ``friction`` (static) is passed to the simulator ("none" for a frictionless cart).
    Returns `SwingData`. Jittable (n_samples, substeps, friction static).
    """
    sensing = sensing if sensing is not None else clean_sensing()
    m, l, J, g = params.pole_mass, params.pole_com, params.pole_inertia, params.gravity
    omega = jnp.sqrt(m * g * l / (J + m * l**2)) if frequency is None else frequency
    fc = params.coulomb_friction if coulomb is None else coulomb
    kv = params.viscous_friction if viscous is None else viscous
    dtype = jnp.result_type(float)
    data = tuple(jnp.asarray(v, dtype) for v in (amplitude, omega, dt, fc, kv))
    init, act = _swing_controller()
    ctrl = Controller(data=data, init_fn=init, act_fn=act, name="swing")
    state0 = jnp.stack([jnp.zeros((), dtype), 0.0, jnp.asarray(theta0, dtype), 0.0])
    k_sim, k_sense = jax.random.split(key)
    roll = simulate(params, ctrl, state0, k_sim, n_steps=n_samples - 1, dt=dt,
                    substeps=substeps, friction=friction)
    t = dt * jnp.arange(n_samples, dtype=dtype)
    meas = sense(sensing, roll.states, dt, k_sense)
    force = jnp.concatenate([roll.forces, roll.forces[-1:]])
    u = jnp.asarray(amplitude, dtype) * jnp.cos(omega * t)
    return SwingData(t=t, measured=meas, force=force, excitation=u, states=roll.states,
                     coulomb=jnp.asarray(fc, dtype), viscous=jnp.asarray(kv, dtype))


# --------------------------------------------------------------------------------------
# A closed-loop rig log (swing-up + balancing), as the lab rig records it
# --------------------------------------------------------------------------------------

RIG_QUANTUM = (5.7373046875e-05, 0.0015339807878856412)  # [m, rad], complexpendulum
RIG_GAIN, RIG_OFFSET = 11.1666666666, -0.22222222  # M1 [N], M0 [N] of params.xml


@struct.dataclass
class RigLog:
    """A simulated closed-loop log in the rig's format (N samples, 1/dt Hz).

    Attributes:
      t: ``(N,)`` [s]; pwm: ``(N,)`` drive command [duty], held over each step;
      x: ``(N,)`` cart position, quantised [m]; theta: ``(N,)`` pole angle,
      quantised and wrapped to (-pi, pi] [rad]; force: ``(N,)`` the force the drive
      applied [N] (the last one repeats); states: ``(N, 4)`` true states.
    """

    t: jax.Array
    pwm: jax.Array
    x: jax.Array
    theta: jax.Array
    force: jax.Array
    states: jax.Array


@dataclasses.dataclass(frozen=True)
class _RigInit:
    inner: object

    def __call__(self, data, key):
        return self.inner(data[0], key)


@dataclasses.dataclass(frozen=True)
class _RigAct:
    """The rig's drive around an inner controller: desired force u -> PWM -> force.

    ``PWM = clip((u - M0)/M1, -0.5, 0.5)`` (the rig inverts its map), and the cart
    receives ``M1 PWM + M0`` while ``|PWM| > 0.001``, 0 otherwise. Equal (no retrace)
    whenever it wraps the same inner ``act_fn``.
    """

    inner: object

    def __call__(self, data, cs, obs, key):
        inner_data, gain, offset = data
        u, cs = self.inner(inner_data, cs, obs, key)
        pwm = jnp.clip((u - offset) / gain, -0.5, 0.5)
        return jnp.where(jnp.abs(pwm) > 1e-3, gain * pwm + offset, 0.0), cs


def rig_drive(inner: Controller, gain=None, offset=None) -> Controller:
    """``inner`` behind the rig's affine drive (`_RigAct`); gain M1 [N], offset M0 [N]
    (default the complexpendulum rig's)."""
    gain = RIG_GAIN if gain is None else gain
    offset = RIG_OFFSET if offset is None else offset
    dtype = jnp.result_type(float)
    return Controller(data=(inner.data, jnp.asarray(gain, dtype),
                            jnp.asarray(offset, dtype)),
                      init_fn=_RigInit(inner.init_fn), act_fn=_RigAct(inner.act_fn),
                      period=inner.period, name="rig_drive")


@functools.partial(jax.jit, static_argnames=("n_steps",))
def _rollout(params, ctrl, state0, key, realism, *, n_steps):
    return simulate(params, ctrl, state0, key, n_steps=n_steps, realism=realism)


def closed_loop_log(params: CartPoleParams, key, *, n_samples: int = 1000,
                    theta0=jnp.pi, gain=RIG_GAIN, offset=RIG_OFFSET,
                    quantum=RIG_QUANTUM, controller: Controller | None = None,
                    realism: Realism | None = None) -> RigLog:
    """A swing-up + balancing log of ``params`` under the model-based controller.

    The pole starts hanging (``theta0``, slightly perturbed by ``key``); the paper's
    controller (`jaxpole.controllers.model_based_from_params`, exact knowledge)
    swings it up in a few seconds and balances it for the rest of the
    ``(n_samples-1) * 0.01`` s (100 Hz). The drive is the rig's affine actuator
    (`rig_drive`: PWM logged, force ``M1 PWM + M0`` while on); the controller sees
    the state as the rig's sensors give it (``realism``, default: the encoder
    quantisation and velocity noise of about one count per sample, so balancing
    chatters at the quantisation level as on the rig). The log holds the quantised
    (``quantum`` [m, rad]) positions with the angle wrapped to (-pi, pi], as the
    complexpendulum rig writes them. The LQR design runs on concrete values; the
    rollout is jitted (cached across plants and keys).
    """
    from jaxpole.controllers.model_based import model_based_from_params
    from jaxpole.dynamics import wrap_angle

    dtype = jnp.result_type(float)
    q = jnp.asarray(quantum, dtype)
    if realism is None:
        realism = Realism(quantisation=jnp.stack([q[0], 0.0, q[1], 0.0]),
                          noise_std=jnp.stack([0.0, 0.5 * q[0], 0.0, 0.5 * q[1]])
                          / SAMPLE_PERIOD)
    inner = model_based_from_params(params) if controller is None else controller
    ctrl = rig_drive(inner, gain, offset)
    k_state, k_sim = jax.random.split(key)
    d0 = 0.05 * jax.random.normal(k_state, (2,), dtype)
    state0 = jnp.stack([d0[0] * 0.5, 0.0, jnp.asarray(theta0, dtype) + d0[1], 0.0])
    roll = _rollout(params, ctrl, state0, k_sim, realism, n_steps=n_samples - 1)
    force = jnp.concatenate([roll.forces, roll.forces[-1:]])
    pwm = jnp.where(force != 0, (force - offset) / gain, 0.0)
    x = quantise(roll.states[:, 0], q[0])
    theta = wrap_angle(quantise(roll.states[:, 2], q[1]))
    t = SAMPLE_PERIOD * jnp.arange(n_samples, dtype=dtype)
    return RigLog(t=t, pwm=pwm, x=x, theta=theta, force=force, states=roll.states)
