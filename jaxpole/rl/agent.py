"""The DDPG agent (Sec. 4.1) from its networks and optax transforms.

Critic target Eq. (36), critic loss Eq. (35), policy gradient Eq. (38), soft target
updates Eq. (37) (`optax.incremental_update`). TD3's stabilisers: ``twin_critic``,
``target_noise`` (smoothed target action), ``policy_delay = d`` (actor and targets
every d critic updates). ``mirror``: half of each critic batch replaced by its mirror
image (`jaxpole.rl.replay.mirror_half`); the actor's batch stays as drawn, so it may
break the symmetry at the hanging rest.

Actions are normalised to [-1, 1] (tanh); the caller scales by the force bound.
Critic parameters are stacked (leading axis 1 or 2) and applied with ``vmap``. Each
optimiser is ``clip_by_global_norm(10)`` then Adam with its rate injected from
``hyper``: rates, gamma, tau and the target noise are traced leaves of `Hyper`
(`scheduled`: the actor's cool-down)."""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import optax
from flax import struct

from jaxpole.env import mirror_features
from jaxpole.rl.networks import DEFAULT_OBS_SCALE, Actor, Critic
from jaxpole.rl.replay import Transition, mirror_half

MAX_GRAD_NORM = 10.0
REWARD_SCALE = 0.01  # rewards are multiplied by this for the critic
TARGET_NOISE_CLIP = 0.5  # [normalised action] clip of the target smoothing noise


@struct.dataclass
class Hyper:
    """The traced numbers of a run (float32 scalars; see `hyper_of`)."""

    gamma: jax.Array
    tau: jax.Array
    actor_lr: jax.Array
    critic_lr: jax.Array
    target_noise: jax.Array
    noise_sigma: jax.Array
    cooldown_start: jax.Array  # iteration where the actor's rate starts to fall
    cooldown_end: jax.Array  # iteration where it reaches 0 (the run's end)


def hyper_of(config) -> Hyper:
    """`Hyper` holding ``config``'s rates as float32 arrays (the cool-down over
    the last fraction ``config.actor_cooldown`` of its ``iterations``)."""
    f = lambda v: jnp.asarray(v, jnp.float32)  # noqa: E731
    return Hyper(gamma=f(config.gamma), tau=f(config.tau),
                 actor_lr=f(config.actor_lr), critic_lr=f(config.critic_lr),
                 target_noise=f(config.target_noise),
                 noise_sigma=f(config.noise_sigma),
                 cooldown_start=f(config.iterations
                                  - config.iterations * config.actor_cooldown),
                 cooldown_end=f(config.iterations))


def scheduled(hyper: Hyper, iteration) -> Hyper:
    """``hyper`` at collection step ``iteration`` (0-based): the actor's rate
    times ``clip((end - iteration) / (end - start), 0, 1)``, so it is constant
    before ``cooldown_start`` and falls linearly to ``actor_lr / k`` at the last of
    the run's iterations (k = ``end - start``, the cool-down's length; k = 0:
    constant)."""
    k = jnp.maximum(hyper.cooldown_end - hyper.cooldown_start, 1.0)
    left = hyper.cooldown_end - jnp.asarray(iteration, jnp.float32)
    return hyper.replace(actor_lr=hyper.actor_lr * jnp.clip(left / k, 0.0, 1.0))


@struct.dataclass
class AgentState:
    actor: Any
    critic: Any  # stacked over critics
    target_actor: Any
    target_critic: Any
    actor_opt: Any
    critic_opt: Any


class Agent(NamedTuple):
    """``init(key, hyper) -> AgentState``; ``update(agent, sample, key, hyper) ->
    (agent, metrics)``; ``act(actor_params, obs) -> action``; ``actor``/``critic``
    the flax modules."""

    init: Any
    update: Any
    act: Any
    actor: Any
    critic: Any


def critic_target(reward, terminated, q_next, gamma, reward_scale=REWARD_SCALE):
    """Eq. (36): ``y = s r + gamma (1 - terminated) min_k Q'_k``.

    ``q_next`` ``(K, B)`` (K critics); truncated transitions have ``terminated = 0``
    and are bootstrapped; ``gamma`` may be ``(B,)`` (n-step: ``gamma ** steps``).
    """
    return reward_scale * reward + gamma * (1.0 - terminated) * jnp.min(q_next, axis=0)


def td_loss(q, y):
    """Eq. (35): mean over critics and batch of ``(y - Q)^2``; ``q`` ``(K, B)``."""
    return jnp.mean((q - jax.lax.stop_gradient(y)[None]) ** 2)


def _optimiser():
    return optax.chain(
        optax.clip_by_global_norm(MAX_GRAD_NORM),
        optax.inject_hyperparams(optax.adam)(learning_rate=1.0),
    )


def _with_rate(opt_state, rate):
    clip, adam = opt_state
    return clip, adam._replace(hyperparams=dict(adam.hyperparams, learning_rate=rate))


def make_agent(config, obs_size: int, extra_size: int = 0) -> Agent:
    """The DDPG agent of ``config`` (a `TrainConfig`) for observations of
    ``obs_size`` numbers (``5 k`` for k frames of history); the critic also sees
    ``extra_size`` numbers after them (``batch.privileged``: the plant's features,
    the same for ``obs`` and ``next_obs``)."""
    frames, rest = divmod(obs_size, len(DEFAULT_OBS_SCALE))
    if rest:
        raise ValueError(f"obs_size = {obs_size} is not a whole number of "
                         f"{len(DEFAULT_OBS_SCALE)}-feature frames")
    scale = DEFAULT_OBS_SCALE * frames
    actor = Actor(hidden=config.hidden, layer_norm=config.layer_norm, obs_scale=scale)
    critic = Critic(hidden=config.hidden, layer_norm=config.layer_norm,
                    obs_scale=scale + (1.0,) * extra_size)
    num_critics = 2 if config.twin_critic else 1
    rounds = config.updates_per_step // config.policy_delay
    tx = _optimiser()
    q_all = jax.vmap(critic.apply, in_axes=(0, None, None))

    def seen(obs, privileged):  # what the critic sees of a state
        return obs if privileged is None else jnp.concatenate(
            [obs, privileged], axis=-1)

    def init(key, hyper: Hyper) -> AgentState:
        ka, kc = jax.random.split(key)
        a_params = actor.init(ka, jnp.zeros((obs_size,), jnp.float32))
        c_in = jnp.zeros((obs_size + extra_size,), jnp.float32)
        c_params = jax.vmap(lambda k: critic.init(k, c_in, jnp.zeros(())))(
            jax.random.split(kc, num_critics))
        return AgentState(
            actor=a_params, critic=c_params,
            target_actor=a_params, target_critic=c_params,
            actor_opt=_with_rate(tx.init(a_params), hyper.actor_lr),
            critic_opt=_with_rate(tx.init(c_params), hyper.critic_lr),
        )

    def critic_step(agent: AgentState, batch: Transition, key, hyper: Hyper):
        if config.mirror:  # the critic's batch only: the actor's stays as drawn
            key, k_mirror = jax.random.split(key)
            batch = mirror_half(k_mirror, batch, mirror_features)
        next_a = actor.apply(agent.target_actor, batch.next_obs)
        eps = hyper.target_noise * jax.random.normal(key, next_a.shape)
        eps = jnp.clip(eps, -TARGET_NOISE_CLIP, TARGET_NOISE_CLIP)
        next_a = jnp.clip(next_a + eps, -1.0, 1.0)
        q_next = q_all(agent.target_critic, seen(batch.next_obs, batch.privileged),
                       next_a)
        gamma = hyper.gamma if batch.steps is None else hyper.gamma**batch.steps
        y = critic_target(batch.reward, batch.terminated, q_next, gamma)

        def loss(cp):
            q = q_all(cp, seen(batch.obs, batch.privileged), batch.action)
            return td_loss(q, y), q

        (cl, q), grads = jax.value_and_grad(loss, has_aux=True)(agent.critic)
        updates, opt = tx.update(grads, _with_rate(agent.critic_opt, hyper.critic_lr),
                                 agent.critic)
        agent = agent.replace(critic=optax.apply_updates(agent.critic, updates),
                              critic_opt=opt)
        return agent, dict(critic_loss=cl, q_mean=jnp.mean(q))

    def actor_step(agent: AgentState, batch: Transition, hyper: Hyper):
        first = jax.tree_util.tree_map(lambda x: x[0], agent.critic)

        def loss(ap):  # Eq. (38): ascend Q(s, mu(s)) of the first critic
            a = actor.apply(ap, batch.obs)
            return -jnp.mean(critic.apply(first, seen(batch.obs, batch.privileged), a))

        al, grads = jax.value_and_grad(loss)(agent.actor)
        updates, opt = tx.update(grads, _with_rate(agent.actor_opt, hyper.actor_lr),
                                 agent.actor)
        new_actor = optax.apply_updates(agent.actor, updates)
        return agent.replace(
            actor=new_actor, actor_opt=opt,
            target_actor=optax.incremental_update(new_actor, agent.target_actor,
                                                  hyper.tau),
            target_critic=optax.incremental_update(agent.critic, agent.target_critic,
                                                   hyper.tau),
        ), al

    def update(agent: AgentState, sample, key, hyper: Hyper):
        """``config.updates_per_step`` updates: rounds of ``policy_delay`` critic
        steps, each on its own batch ``sample(key)``, then one actor step and the
        soft target updates on the last batch. If a loss is not finite the agent
        is returned unchanged and ``metrics["finite"]`` is False."""

        def one_round(agent, k):
            k_s, k_n = jax.random.split(k)
            batches = jax.vmap(sample)(jax.random.split(k_s, config.policy_delay))
            agent, m = jax.lax.scan(
                lambda a, xs: critic_step(a, xs[0], xs[1], hyper), agent,
                (batches, jax.random.split(k_n, config.policy_delay)))
            last = jax.tree_util.tree_map(lambda x: x[-1], batches)
            agent, al = actor_step(agent, last, hyper)
            return agent, dict(jax.tree_util.tree_map(jnp.mean, m), actor_loss=al)

        new, m = jax.lax.scan(one_round, agent, jax.random.split(key, rounds))
        m = jax.tree_util.tree_map(jnp.mean, m)
        finite = jnp.isfinite(m["critic_loss"]) & jnp.isfinite(m["actor_loss"])
        new = jax.tree_util.tree_map(lambda n, o: jnp.where(finite, n, o), new, agent)
        return new, dict(m, finite=finite)

    def act(actor_params, obs):
        return actor.apply(actor_params, obs)

    return Agent(init=init, update=update, act=act, actor=actor, critic=critic)
