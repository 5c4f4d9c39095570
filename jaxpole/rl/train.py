"""The whole DDPG training run as pure, jittable functions (STYLE.md rule 5).

``trainer = make_train(config)`` gives

* ``trainer.init(key) -> TrainState`` (networks, optimisers, replay buffer, N
  environments, noise state, key, counters);
* ``trainer.chunk(state) -> (state, metrics)``: ``config.chunk_iterations`` iterations
  of a ``lax.scan``; each iteration steps all N environments once with the noisy
  policy, writes N transitions to the buffer and does ``updates_per_step`` gradient
  updates (once the buffer holds ``warmup_steps``). ``metrics`` are per-iteration
  arrays ``(chunk_iterations,)``. With ``config.validation_plants > 0`` the chunk
  ends by scoring the greedy actor on the validation set (`jaxpole.rl.validation`;
  ``metrics["validation_success"]``) and keeping the best actor so far in
  ``state.best`` (a `Best`), which is what `run_training` exports (with
  ``validation_every = v`` after every v iterations of the chunk instead, and with
  ``validation_from`` only from that iteration on; the metric is NaN before); with
  ``config.actor_average > 0`` the Polyak-averaged actor ``state.average`` is scored
  too (``metrics["validation_average"]``) and may be kept instead. With
  ``config.handover`` (a frozen, exported balancing actor) the environments are
  driven by that actor whenever the newest observation has ``|theta| <
  handover_threshold``, as in the composite controller; the agent's action is then
  ignored by the environment, so its Q-value there does not depend on the action and
  bootstrapping stays consistent;
* ``trainer.train(key) -> (state, metrics)``: init plus all chunks, one pure function:
  ``jax.jit(trainer.train)(key)`` or ``jax.jit(jax.vmap(trainer.train))(keys)`` for
  several seeds in one call.

The host drives ``chunk`` in `run_training` to show progress, checkpoint between chunks
(resuming restores the same `TrainState`, so the result equals an uninterrupted run bit
for bit) and stop at a non-finite loss: ``state.nonfinite_update`` records the first
update whose loss was not finite (the agent is left at its last finite values) and
`check_finite` raises ``FloatingPointError`` naming it.

``make_train`` validates the configuration (`TrainConfig`) before anything is traced.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from jaxpole import env as envlib
from jaxpole.rl import noise as noiselib
from jaxpole.rl.config import TrainConfig
from jaxpole.rl.ddpg import AgentState, lr_multiplier, make_ddpg, soft_update
from jaxpole.rl.history import frame_width, make_frame, view
from jaxpole.rl.networks import actor_force
from jaxpole.rl.replay import ReplayBuffer, Transition, make_replay
from jaxpole.rl.validation import make_validation


@struct.dataclass
class TrainState:
    agent: AgentState
    buffer: ReplayBuffer
    env_state: Any
    obs: jax.Array  # (N, w * obs_history) history frames, newest first (history.py)
    noise: jax.Array  # (N,) OU state
    key: jax.Array
    iteration: jax.Array  # int32 collection steps done
    updates: jax.Array  # int32 gradient updates done
    nonfinite_update: jax.Array  # int32, -1 = all finite so far
    window: Any = None  # n-step: the last n one-step transitions per env (n_step > 1)
    best: Any = None  # `Best` when the config validates (validation_plants > 0)
    average: Any = None  # Polyak-averaged actor params (actor_average > 0)


@struct.dataclass
class Best:
    """The best actor by greedy validation so far (`jaxpole.rl.validation`)."""

    actor: Any  # flax params
    score: jax.Array  # float32 validation success rate, -1 before the first chunk
    iteration: jax.Array  # int32 iteration at which it was scored


class _Window(NamedTuple):
    """The last ``n`` one-step transitions of every env, oldest first: leaves
    ``(n, N, ...)``; ``done`` = terminated or truncated (the episode ended there)."""

    obs: jax.Array
    action: jax.Array
    reward: jax.Array
    next_obs: jax.Array
    terminated: jax.Array
    done: jax.Array
    privileged: Any = None  # (n, N, F) the critic's extra features (privileged_*)
    next_privileged: Any = None  # (n, N, F) those of next_obs (privileged_state)


def n_step_transition(w: _Window, gamma: float) -> Transition:
    """The n-step transition starting at the oldest step of the window ``w``.

    ``reward = sum_k gamma^k r_k`` over the steps up to and including the first one
    that ended its episode (or all n); ``next_obs``/``terminated`` are those of that
    last step and ``steps`` its count, so the target bootstraps with
    ``gamma ** steps`` unless the episode terminated (truncation bootstraps).
    """
    n = w.reward.shape[0]
    not_done = 1.0 - w.done.astype(jnp.float32)
    alive = jnp.concatenate(
        [jnp.ones_like(not_done[:1]), jnp.cumprod(not_done, axis=0)[:-1]], axis=0
    )  # 1 while no earlier step of the window ended the episode
    disc = (gamma ** jnp.arange(n, dtype=jnp.float32)).reshape(
        (n,) + (1,) * (w.reward.ndim - 1)
    )
    ret = jnp.sum(disc * alive * w.reward, axis=0)
    last = jnp.where(jnp.arange(n).reshape(disc.shape) == n - 1, 1.0, 1.0 - not_done)
    sel = alive * last  # one-hot over k: the step the return stops at
    count = jnp.arange(1, n + 1, dtype=jnp.float32).reshape(disc.shape)
    steps = jnp.sum(sel * count, axis=0)
    next_obs = jnp.sum(sel[..., None] * w.next_obs, axis=0)
    next_privileged = None
    if w.next_privileged is not None:
        next_privileged = jnp.sum(sel[..., None] * w.next_privileged, axis=0)
    term = jnp.sum(sel * w.terminated, axis=0)
    return Transition(
        obs=w.obs[0],
        action=w.action[0],
        reward=ret,
        next_obs=next_obs,
        terminated=term,
        steps=steps,
        privileged=None if w.privileged is None else w.privileged[0],
        next_privileged=next_privileged,
    )


class Trainer(NamedTuple):
    init: Any
    chunk: Any
    train: Any
    act: Any
    config: TrainConfig
    env_params: envlib.EnvParams
    # the pieces of a validated chunk, for drivers that validate elsewhere
    # (`jaxpole.rl.overlap`): ``advance(ts) -> (ts, metrics)`` runs ``every``
    # iterations without validating; ``validate(actor) -> score`` (None without
    # validation) is the score `chunk` keeps the best actor by
    advance: Any = None
    validate: Any = None
    every: int | None = None


def _load_start_states(path: str | None):
    if path is None:
        return None
    try:
        return np.load(path, allow_pickle=False)
    except Exception as err:  # numpy raises several kinds for a bad file
        raise ValueError(
            f"TrainConfig.start_states = {path!r} is not a readable .npy array: "
            f"{type(err).__name__}: {err}"
        ) from err


def make_env_params(config: TrainConfig) -> envlib.EnvParams:
    return envlib.make_env_params(
        config.task,
        noise_variance=config.noise_variance,
        dt=config.dt,
        episode_seconds=config.episode_seconds,
        substeps=config.substeps,
        noise_space=config.noise_space,
        filter_start=config.filter_start,
        crash_penalty=config.crash_penalty,
        x0=config.init_x,
        v0=config.init_x_dot,
        theta0=config.init_theta,
        theta_dot0=config.init_theta_dot,
        x_weight=config.x_weight,
        x_dot_weight=config.x_dot_weight,
        energy_weight=config.energy_weight,
        top_start_fraction=config.top_start_fraction,
        start_states=_load_start_states(config.start_states),
        start_states_fraction=config.start_states_fraction,
    )


def make_train(
    config: TrainConfig,
    env_params: envlib.EnvParams | None = None,
    validate=None,
) -> Trainer:
    """Build the training functions for ``config`` (see the module docstring).

    ``env_params`` replaces the environment built from ``config``; ``validate``, a
    traceable ``score(actor_params) -> scalar`` (higher is better), replaces the
    validation of `jaxpole.rl.validation` (used when ``config.validation_plants >
    0``) for keeping the best actor.
    """
    if not isinstance(config, TrainConfig):
        raise TypeError(f"config must be a TrainConfig, got {type(config).__name__}")
    config.validate()
    p = env_params if env_params is not None else make_env_params(config)
    n = config.num_envs
    n_plant = len(p.ranges.bounds) if config.privileged_critic else 0
    n_priv = n_plant + (envlib.OBS_SIZE if config.privileged_state else 0)
    agent_init, agent_update, act = make_ddpg(config, n_plant)

    def critic_extra(plant, state):
        """``(N, n_priv)`` what only the critic sees of envs with these plants in
        these true states, or None."""
        parts = []
        if config.privileged_critic:
            parts.append(envlib.plant_features(plant, p.ranges))
        if config.privileged_state:
            parts.append(envlib.features(state))
        if not parts:
            return None
        return parts[0] if len(parts) == 1 else jnp.concatenate(parts, axis=-1)

    buf_init, buf_add, buf_sample = make_replay(config.buffer_size)
    v_reset = jax.vmap(envlib.reset, in_axes=(0, None))
    v_step = jax.vmap(envlib.step, in_axes=(0, 0, 0, None))
    scales = noiselib.env_scales(n, config.per_env_noise)
    force_limit = p.base.force_limit
    k_hist, with_actions = config.obs_history, config.action_history
    validate = validate if validate is not None else make_validation(config)
    handover = None
    if config.handover is not None:
        from jaxpole.rl.policy import load_force_fn

        handover, k_handover, a_handover = load_force_fn(config.handover)
        if k_handover > k_hist:
            raise ValueError(
                f"TrainConfig.handover: the actor needs obs_history = {k_handover}, "
                f"more than this run's {k_hist}"
            )
        if a_handover and not with_actions:
            raise ValueError(
                "TrainConfig.handover: the actor reads applied actions "
                "(action_history), this run's history has none"
            )

    # noise_fraction < 1: the last envs observe the true state (static mask)
    n_noisy = round(config.noise_fraction * n)
    clean = None if n_noisy == n else (jnp.arange(n) >= n_noisy)[:, None]

    def seen_by_actor(obs, state):
        """``(N, 5)``: the env's observation, or the true state's features in the
        noise-free envs of ``noise_fraction``."""
        return obs if clean is None else jnp.where(clean, envlib.features(state), obs)

    def init(key) -> TrainState:
        k_agent, k_env, k_run = jax.random.split(key, 3)
        agent = agent_init(k_agent)
        obs, env_state = v_reset(jax.random.split(k_env, n), p)
        obs = seen_by_actor(obs, env_state.state)
        obs = jnp.tile(make_frame(obs, 0.0, with_actions), (1, k_hist))
        z = jnp.zeros((), jnp.float32)
        ns = config.n_step
        example = Transition(
            obs=obs[0],
            action=z,
            reward=z,
            next_obs=obs[0],
            terminated=z,
            steps=z if ns > 1 else None,
            privileged=jnp.zeros((n_priv,), jnp.float32) if n_priv else None,
            next_privileged=jnp.zeros((n_priv,), jnp.float32)
            if config.privileged_state
            else None,
        )
        window = None
        if ns > 1:
            zn = jnp.zeros((ns, n), jnp.float32)
            window = _Window(
                obs=jnp.zeros((ns,) + obs.shape, jnp.float32),
                action=zn,
                reward=zn,
                next_obs=jnp.zeros((ns,) + obs.shape, jnp.float32),
                terminated=zn,
                done=zn,
                privileged=jnp.zeros((ns, n, n_priv), jnp.float32) if n_priv else None,
                next_privileged=jnp.zeros((ns, n, n_priv), jnp.float32)
                if config.privileged_state
                else None,
            )
        i0 = jnp.zeros((), jnp.int32)
        return TrainState(
            agent=agent,
            buffer=buf_init(example),
            env_state=env_state,
            obs=obs,
            noise=jnp.zeros((n,), jnp.float32),
            key=k_run,
            iteration=i0,
            updates=i0,
            nonfinite_update=i0 - 1,
            window=window,
            best=None
            if validate is None
            else Best(actor=agent.actor, score=jnp.float32(-1.0), iteration=i0),
            average=agent.actor if config.actor_average > 0 else None,
        )

    def iteration(ts: TrainState, _):
        key, k_noise, k_env, k_upd = jax.random.split(ts.key, 4)
        tick = ts.iteration.astype(jnp.float32) * n / config.decay_every
        eps = noiselib.epsilon(tick, config.eps_start, config.eps_end, config.eps_decay)
        unit, noise_state = noiselib.next_noise(
            config.noise, k_noise, ts.noise, config.noise_sigma, config.ou_theta
        )
        mu = act(ts.agent.actor, ts.obs)
        action = jnp.clip(mu + eps * scales * unit, -1.0, 1.0)
        force = actor_force(action, force_limit, config.action_friction)
        if handover is not None:  # the frozen balancer acts near the top
            newest = ts.obs[:, : envlib.OBS_SIZE]
            theta = jnp.arctan2(newest[:, 2], newest[:, 3])
            near = jnp.abs(theta) < config.handover_threshold
            seen = view(ts.obs, k_hist, with_actions, k_handover, a_handover)
            force = jnp.where(near, handover(seen), force)
        obs, env_state, reward, term, trunc, info = v_step(
            jax.random.split(k_env, n), ts.env_state, force, p
        )
        done = term | trunc
        obs = seen_by_actor(obs, env_state.state)
        final_obs = seen_by_actor(info["final_obs"], info["final_state"])
        if with_actions or k_hist > 1:  # newest first (history.py)
            applied = force / force_limit if with_actions else None
            older = ts.obs[:, : (k_hist - 1) * frame_width(with_actions)]
            next_obs = jnp.concatenate(
                [make_frame(final_obs, applied, with_actions), older], axis=1
            )
            first = make_frame(obs, 0.0, with_actions)  # a new episode: filled
            latest = make_frame(obs, applied, with_actions)
            obs = jnp.where(
                done[:, None],
                jnp.tile(first, (1, k_hist)),
                jnp.concatenate([latest, older], axis=1),
            )
        else:
            next_obs = final_obs
        noise_state = jnp.where(done, 0.0, noise_state)
        tr = Transition(
            obs=ts.obs,
            action=action,
            reward=reward,
            next_obs=next_obs,
            terminated=term.astype(jnp.float32),
            # the plant and state of this transition, before any reset
            privileged=critic_extra(ts.env_state.plant, ts.env_state.state),
            next_privileged=critic_extra(ts.env_state.plant, info["final_state"])
            if config.privileged_state
            else None,
        )
        window = ts.window
        if config.n_step > 1:
            step_w = _Window(
                obs=tr.obs,
                action=tr.action,
                reward=tr.reward,
                next_obs=tr.next_obs,
                terminated=tr.terminated,
                done=done.astype(jnp.float32),
                privileged=tr.privileged,
                next_privileged=tr.next_privileged,
            )
            window = jax.tree_util.tree_map(
                lambda w, x: jnp.concatenate([w[1:], x[None]], axis=0), window, step_w
            )
            full = ts.iteration >= config.n_step - 1
            buffer = jax.lax.cond(
                full,
                lambda b: buf_add(b, n_step_transition(window, config.gamma)),
                lambda b: b,
                ts.buffer,
            )
        else:
            buffer = buf_add(ts.buffer, tr)

        lr_scale = lr_multiplier(config, ts.iteration)

        def one_update(carry, xs):
            agent, bad = carry
            k, j = xs
            k_s, k_u = jax.random.split(k)
            batch = buf_sample(buffer, k_s, config.batch_size)
            actor_step = (ts.updates + j) % config.policy_delay == (
                config.policy_delay - 1
            )
            agent, m = agent_update(agent, batch, k_u, actor_step, lr_scale)
            return (agent, bad | ~m["finite"]), m

        def do_updates(agent):
            (agent, bad), m = jax.lax.scan(
                one_update,
                (agent, jnp.zeros((), bool)),
                (
                    jax.random.split(k_upd, config.updates_per_step),
                    jnp.arange(config.updates_per_step, dtype=jnp.int32),
                ),
            )
            return agent, bad, jax.tree_util.tree_map(jnp.mean, m)

        def skip(agent):
            z = jnp.zeros((), jnp.float32)
            return (
                agent,
                jnp.zeros((), bool),
                dict(
                    critic_loss=z,
                    actor_loss=z,
                    q_mean=z,
                    finite=jnp.ones((), jnp.float32),
                ),
            )

        ready = buffer.size >= max(config.warmup_steps, config.batch_size)
        halted = ts.nonfinite_update >= 0
        agent, bad, m = jax.lax.cond(ready & ~halted, do_updates, skip, ts.agent)
        updates = ts.updates + jnp.where(ready & ~halted, config.updates_per_step, 0)
        nonfinite = jnp.where(
            (ts.nonfinite_update < 0) & bad, updates, ts.nonfinite_update
        )
        f = lambda x: jnp.sum(jnp.where(done, x, 0).astype(jnp.float32))  # noqa: E731
        metrics = dict(
            episodes=jnp.sum(done).astype(jnp.float32),
            return_sum=f(info["episode_return"]),
            success_sum=f(info["success"]),
            crash_sum=f(term),
            length_sum=f(info["episode_length"]),
            reward_mean=jnp.mean(reward),
            epsilon=eps,
            critic_loss=m["critic_loss"],
            actor_loss=m["actor_loss"],
            q_mean=m["q_mean"],
        )
        new = TrainState(
            agent=agent,
            buffer=buffer,
            env_state=env_state,
            obs=obs,
            noise=noise_state,
            key=key,
            iteration=ts.iteration + 1,
            updates=updates,
            nonfinite_update=nonfinite,
            window=window,
            best=ts.best,
            average=None
            if ts.average is None
            else soft_update(ts.average, agent.actor, config.actor_average),
        )
        return new, metrics

    def keep_best(ts: TrainState, m: dict):
        def offer(best: Best, actor, score) -> Best:
            better = score >= best.score  # a tie goes to the longer-trained actor
            pick = lambda new, old: jnp.where(better, new, old)  # noqa: E731
            return Best(
                actor=jax.tree_util.tree_map(pick, actor, best.actor),
                score=pick(score, best.score),
                iteration=pick(ts.iteration, best.iteration),
            )

        length = m["episodes"].shape[0]
        full = lambda v: jnp.full((length,), v)  # noqa: E731
        if config.validation_from > 0:  # not yet: NaN in the metrics, never kept
            due = ts.iteration >= config.validation_from

            def score_of(actor):
                s = jax.lax.cond(due, validate, lambda a: jnp.float32(-2.0), actor)
                return s, jnp.where(due, s, jnp.nan)
        else:

            def score_of(actor):
                s = validate(actor)
                return s, s

        score, shown = score_of(ts.agent.actor)
        best = offer(ts.best, ts.agent.actor, score)
        m = dict(m, validation_success=full(shown))
        if ts.average is not None:
            score_avg, shown_avg = score_of(ts.average)
            best = offer(best, ts.average, score_avg)
            m = dict(m, validation_average=full(shown_avg))
        return ts.replace(best=best), m

    every = config.validation_every or config.chunk_iterations

    def advance(ts: TrainState):
        return jax.lax.scan(iteration, ts, None, length=every)

    def validated_part(ts: TrainState, _):
        return keep_best(*advance(ts))

    def chunk(ts: TrainState):
        if validate is None:
            return jax.lax.scan(iteration, ts, None, length=config.chunk_iterations)
        if every == config.chunk_iterations:
            return validated_part(ts, None)
        ts, m = jax.lax.scan(
            validated_part, ts, None, length=config.chunk_iterations // every
        )
        return ts, jax.tree_util.tree_map(lambda x: x.reshape((-1,) + x.shape[2:]), m)

    def train(key):
        ts = init(key)

        def body(ts, _):
            return chunk(ts)

        ts, m = jax.lax.scan(body, ts, None, length=config.num_chunks)
        return ts, jax.tree_util.tree_map(lambda x: x.reshape((-1,) + x.shape[2:]), m)

    return Trainer(
        init=init, chunk=chunk, train=train, act=act, config=config, env_params=p,
        advance=advance, validate=validate, every=every,
    )


def check_finite(ts: TrainState) -> None:
    """Raise ``FloatingPointError`` if an update (of any seed) had a non-finite loss."""
    bad = jax.device_get(ts.nonfinite_update)
    if (bad >= 0).any():
        import numpy as np

        first = int(np.min(np.where(bad >= 0, bad, np.iinfo(np.int32).max)))
        raise FloatingPointError(
            f"non-finite loss at gradient update {first} (iteration "
            f"{int(np.max(jax.device_get(ts.iteration)))}); training stopped, "
            "the agent "
            "holds its last finite weights"
        )


def summarize_chunk(m: dict) -> dict:
    """Host-side summary of one chunk's metrics (means over completed episodes)."""
    import numpy as np

    m = jax.device_get(m)
    eps = float(np.sum(m["episodes"]))
    div = max(eps, 1.0)
    return dict(
        episodes=eps,
        mean_return=float(np.sum(m["return_sum"]) / div) if eps else float("nan"),
        success_rate=float(np.sum(m["success_sum"]) / div) if eps else float("nan"),
        crash_rate=float(np.sum(m["crash_sum"]) / div) if eps else float("nan"),
        mean_length=float(np.sum(m["length_sum"]) / div) if eps else float("nan"),
        epsilon=float(np.asarray(m["epsilon"])[-1]),
        critic_loss=float(np.mean(m["critic_loss"])),
        actor_loss=float(np.mean(m["actor_loss"])),
        **(
            {
                k: float(np.asarray(m[k])[-1])
                for k in ("validation_success", "validation_average")
                if k in m
            }
        ),
    )
