"""The whole DDPG training run as pure, jittable functions (PureJaxRL's shape).

``trainer = make_train(config)`` (`make_env`, `make_agent`, `noise`, `nstep`,
`replay`) has ``init(key, hyper=None, env_params=None) -> TrainState``;
``chunk(state) -> (state, metrics)``, ``chunk_iterations`` scanned iterations (act in
N environments, store through the n-step window, ``updates_per_step`` updates after
the warm-up); and ``train(key, hyper=None, env_params=None)``, init and every chunk:
``jax.jit(jax.vmap(trainer.train))(keys)`` trains seeds in one program (``in_axes=(0,
None, 0)``: each seed its own env params, e.g. its balancer).

Rates and env params (a hand-over balancer's weights included) are state: equal
shapes share one program. At a non-finite loss the agent keeps its last finite
weights, updates stop and ``state.nonfinite_iteration`` records it (`check_finite`
raises)."""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
from flax import struct

from jaxpole.rl.agent import AgentState, Hyper, hyper_of, make_agent, scheduled
from jaxpole.rl.config import TrainConfig
from jaxpole.rl.envs import make_env
from jaxpole.rl.noise import DECAY_EVERY, NOISES, env_scales, epsilon
from jaxpole.rl.nstep import make_nstep
from jaxpole.rl.replay import ReplayBuffer, Transition, make_replay


@struct.dataclass
class ActorAverage:
    """The running mean of the actor's weights over a run's last iterations
    (``TrainConfig.actor_average``): after each iteration ``i >= start``,
    ``params += (actor - params) / count`` with ``count`` the iterations averaged."""

    params: Any
    count: jax.Array  # float32, iterations averaged so far
    start: jax.Array  # float32, the first iteration averaged (0-based)


@struct.dataclass
class TrainState:
    agent: AgentState
    hyper: Hyper
    buffer: ReplayBuffer
    env_state: Any
    env_params: Any  # the env's params (unbatched over the N envs), e.g. EnvParams
    obs: jax.Array  # (N, F) what the policy sees now
    noise: jax.Array  # (N,) exploration state
    window: Any  # the n-step window (None for n_step = 1)
    key: jax.Array
    iteration: jax.Array  # int32 collection steps done
    nonfinite_iteration: jax.Array  # int32, -1 while every loss was finite
    average: ActorAverage | None = None  # None unless config.actor_average


class Trainer(NamedTuple):
    init: Any
    chunk: Any
    train: Any
    act: Any
    config: TrainConfig
    env: Any
    env_params: Any


def make_train(config: TrainConfig, env=None, env_params=None, *,
               balancer=None) -> Trainer:
    """The training functions of ``config`` (module docstring); ``balancer`` (a
    `jaxpole.rl.envs.Balancer`, swing-up only) hands over to it near the top, its
    weights in the env params (``trainer.env_params.weights``). ``env`` (with
    ``env_params``, default its ``default_params``) replaces the environment that
    `make_env` composes from ``config.env`` and ``balancer``: any
    ``reset``/``step`` pair with ``observation_size`` and ``info["final_obs"]``
    (and ``info["plant_features"]`` for a privileged critic)."""
    if not isinstance(config, TrainConfig):
        raise TypeError(f"config must be a TrainConfig, got {type(config).__name__}")
    config.validate()
    if env is None:
        env, params = make_env(config.task, config.env, balancer)
    elif balancer is not None:
        raise ValueError("make_train: give a balancer or an env, not both (the "
                         "env would have to hold the balancer itself)")
    else:
        params = env.default_params if env_params is None else env_params
    n = config.num_envs
    extra = len(params.ranges.bounds) if config.privileged_critic else 0
    agent = make_agent(config, env.observation_size, extra)
    explore = NOISES[config.noise](n)
    window_init, window_push = make_nstep(config.n_step)
    buf_init, buf_add, buf_sample = make_replay(config.buffer_size)
    scales = env_scales(n, config.per_env_noise)
    v_reset = jax.vmap(env.reset, in_axes=(0, None))
    v_step = jax.vmap(env.step, in_axes=(0, 0, 0, None))
    ready_size = max(config.warmup_steps, config.batch_size)

    def critic_extra(info):  # what only the critic sees (privileged_critic)
        return info["plant_features"].astype(jnp.float32) if extra else None

    def init(key, hyper: Hyper | None = None, env_params=None) -> TrainState:
        hyper = hyper_of(config) if hyper is None else hyper
        env_params = params if env_params is None else env_params
        k_agent, k_env, k_run = jax.random.split(key, 3)
        obs, env_state = v_reset(jax.random.split(k_env, n), env_params)
        obs = obs.astype(jnp.float32)
        z = jnp.zeros((n,), jnp.float32)
        example = Transition(
            obs=obs, action=z, reward=z, next_obs=obs, terminated=z,
            steps=z if config.n_step > 1 else None,
            privileged=jnp.zeros((n, extra), jnp.float32) if extra else None,
        )
        agent_state = agent.init(k_agent, hyper)
        average = None
        if config.actor_average:
            average = ActorAverage(
                params=agent_state.actor, count=jnp.zeros((), jnp.float32),
                start=average_start(hyper.cooldown_end, config.actor_average))
        return TrainState(
            agent=agent_state,
            hyper=hyper,
            buffer=buf_init(jax.tree_util.tree_map(lambda x: x[0], example)),
            env_state=env_state,
            env_params=env_params,
            obs=obs,
            noise=explore.init(),
            window=window_init(example._replace(steps=None)),
            key=k_run,
            iteration=jnp.zeros((), jnp.int32),
            nonfinite_iteration=-jnp.ones((), jnp.int32),
            average=average,
        )

    def iteration(ts: TrainState, _):
        key, k_noise, k_env, k_upd = jax.random.split(ts.key, 4)
        # 1. act: Eq. (39), Table 2's decay per noise.DECAY_EVERY env steps
        # the tick length is divided at run time (not folded into a multiply by
        # its rounded reciprocal), so the schedule's bits do not depend on XLA's
        # constant folding
        every = jax.lax.optimization_barrier(jnp.float32(DECAY_EVERY))
        eps = epsilon(ts.iteration.astype(jnp.float32) * n / every)
        unit, noise = explore.sample(k_noise, ts.noise, ts.hyper.noise_sigma)
        action = jnp.clip(agent.act(ts.agent.actor, ts.obs) + eps * scales * unit,
                          -1.0, 1.0)
        force_limit = jnp.asarray(ts.env_params.base.force_limit, jnp.float32)  # [N]
        obs, env_state, reward, term, trunc, info = v_step(
            jax.random.split(k_env, n), ts.env_state, force_limit * action,
            ts.env_params)
        done = term | trunc
        # 2. store: the transition ends at the final observation, before any reset
        step = Transition(
            obs=ts.obs, action=action, reward=reward.astype(jnp.float32),
            next_obs=info["final_obs"].astype(jnp.float32),
            terminated=term.astype(jnp.float32), privileged=critic_extra(info),
        )
        window, out = window_push(ts.window, step, done, ts.hyper.gamma)
        buffer = buf_add(ts.buffer, out, ts.iteration >= config.n_step - 1)
        # 3. learn
        learning = (buffer.size >= ready_size) & (ts.nonfinite_iteration < 0)

        def learn(a):
            return agent.update(a, lambda k: buf_sample(buffer, k, config.batch_size),
                                k_upd, scheduled(ts.hyper, ts.iteration))

        def wait(a):
            zero = jnp.zeros((), jnp.float32)
            return a, dict(critic_loss=zero, q_mean=zero, actor_loss=zero,
                           finite=jnp.ones((), bool))

        new_agent, m = jax.lax.cond(learning, learn, wait, ts.agent)
        average = ts.average
        if average is not None:
            on = ts.iteration.astype(jnp.float32) >= average.start
            count = average.count + on.astype(jnp.float32)
            w = jnp.where(on, 1.0 / jnp.maximum(count, 1.0), 0.0)
            average = average.replace(count=count, params=jax.tree_util.tree_map(
                lambda a, x: a + w * (x - a), average.params, new_agent.actor))
        nonfinite = jnp.where((ts.nonfinite_iteration < 0) & ~m["finite"],
                              ts.iteration, ts.nonfinite_iteration)
        ended = lambda x: jnp.sum(jnp.where(done, x, 0).astype(jnp.float32))  # noqa
        metrics = dict(
            episodes=jnp.sum(done).astype(jnp.float32),
            return_sum=ended(info["episode_return"]),
            success_sum=ended(info["success"]),
            crash_sum=ended(term),
            length_sum=ended(info["episode_length"]),
            epsilon=eps,
            critic_loss=m["critic_loss"],
            actor_loss=m["actor_loss"],
            q_mean=m["q_mean"],
        )
        return TrainState(
            agent=new_agent, hyper=ts.hyper, buffer=buffer, env_state=env_state,
            env_params=ts.env_params, obs=obs.astype(jnp.float32),
            noise=explore.reset(noise, done),
            window=window, key=key, iteration=ts.iteration + 1,
            nonfinite_iteration=nonfinite, average=average,
        ), metrics

    def chunk(ts: TrainState):
        return jax.lax.scan(iteration, ts, None, length=config.chunk_iterations)

    def train(key, hyper: Hyper | None = None, env_params=None):
        ts, m = jax.lax.scan(lambda s, _: chunk(s), init(key, hyper, env_params),
                             None, length=config.num_chunks)
        return ts, jax.tree_util.tree_map(lambda x: x.reshape((-1,) + x.shape[2:]), m)

    return Trainer(init=init, chunk=chunk, train=train, act=agent.act,
                   config=config, env=env, env_params=params)


def average_start(iterations, fraction: float):
    """The first iteration (0-based, float32) of the averaging window: the last
    ``round(iterations * fraction)`` of ``iterations``."""
    end = jnp.asarray(iterations, jnp.float32)
    return end - jnp.round(end * fraction)


def exported_actor(ts: TrainState):
    """The actor a run exports and validates: the running mean of its weights
    (`ActorAverage`) once the averaging has started, else the actor itself. Works
    on one seed's state and on states stacked over seeds."""
    average = getattr(ts, "average", None)
    if average is None:
        return ts.agent.actor
    started = average.count > 0

    def pick(avg, actor):
        extra = (1,) * (avg.ndim - started.ndim)
        use = jnp.reshape(started, jnp.shape(started) + extra)
        return jnp.where(use, avg, actor)

    return jax.tree_util.tree_map(pick, average.params, ts.agent.actor)


def state_bytes(trainer: Trainer, env_params=None) -> tuple[int, int]:
    """``(total, per_transition)``: the bytes of one seed's `TrainState`
    (``trainer.init``'s, evaluated abstractly: nothing is allocated) and of one
    replay-buffer entry (the buffer holds ``config.buffer_size`` of them)."""
    import numpy as np

    shapes = jax.eval_shape(trainer.init, jax.random.key(0), None, env_params)

    def nbytes(tree) -> int:
        return sum(int(np.prod(x.shape)) * getattr(x.dtype, "itemsize", 8)
                   for x in jax.tree_util.tree_leaves(tree))

    per = nbytes(shapes.buffer.data) // max(trainer.config.buffer_size, 1)
    return nbytes(shapes), per


def check_finite(ts: TrainState) -> None:
    """Raise ``FloatingPointError`` if a loss (of any seed) was not finite."""
    import numpy as np

    bad = np.asarray(jax.device_get(ts.nonfinite_iteration))
    if (bad >= 0).any():
        raise FloatingPointError(
            f"non-finite loss at iteration {int(bad[bad >= 0].min())}; training "
            "stopped, the agent holds its last finite weights")


def summarize_chunk(m: dict) -> dict:
    """Host-side summary of one chunk's metrics (means over completed episodes)."""
    import numpy as np

    m = jax.device_get(m)
    eps = float(np.sum(m["episodes"]))
    per = (lambda k: float(np.sum(m[k]) / eps)) if eps else (lambda k: float("nan"))
    return dict(
        episodes=eps,
        mean_return=per("return_sum"),
        success_rate=per("success_sum"),
        crash_rate=per("crash_sum"),
        mean_length=per("length_sum"),
        epsilon=float(np.asarray(m["epsilon"])[-1]),
        critic_loss=float(np.mean(m["critic_loss"])),
        actor_loss=float(np.mean(m["actor_loss"])),
    )
