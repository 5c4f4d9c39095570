"""DDPG (Sec. 4.1): critic target Eq. (36), critic loss Eq. (35), deterministic policy
gradient Eq. (38), soft target updates Eq. (37); optionally twin critics and target
policy smoothing (TD3's stabilisers, Fujimoto et al. 2018).

Actions are normalised to [-1, 1] (the actor's tanh); the environment multiplies by the
force bound. Critic parameters are stacked with a leading axis of size ``num_critics``
(1 for DDPG, 2 for twin critics) and applied with ``vmap``.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import optax
from flax import struct

from jaxpole.rl.config import TrainConfig
from jaxpole.rl.history import history_scale
from jaxpole.rl.networks import DEFAULT_OBS_SCALE, Actor, Critic
from jaxpole.rl.replay import Transition


@struct.dataclass
class AgentState:
    actor: Any
    critic: Any  # stacked over critics
    target_actor: Any
    target_critic: Any
    actor_opt: Any
    critic_opt: Any


def soft_update(target, online, tau):
    """Eq. (37): ``target <- tau online + (1 - tau) target``, leaf by leaf."""
    return jax.tree_util.tree_map(
        lambda t, o: tau * o + (1.0 - tau) * t, target, online
    )


def critic_target(reward, terminated, q_next, gamma, reward_scale=1.0):
    """Eq. (36): ``y = s r + gamma (1 - terminated) Q'`` with ``Q' = min_k Q'_k``.

    ``q_next`` has shape ``(K, B)`` (K critics); truncated transitions have
    ``terminated = 0`` and are bootstrapped. ``gamma`` may be ``(B,)`` (n-step
    transitions: ``gamma ** steps``).
    """
    return reward_scale * reward + gamma * (1.0 - terminated) * jnp.min(q_next, axis=0)


def td_loss(q, y):
    """Eq. (35): mean over critics and batch of ``(y - Q)^2``; ``q`` ``(K, B)``."""
    return jnp.mean((q - jax.lax.stop_gradient(y)[None]) ** 2)


def privileged_scale(config: TrainConfig, privileged_size: int = 0) -> tuple:
    """Input scale of what only the critic sees, after the observations:
    ``privileged_size`` plant features (already O(1), scale 1), then with
    ``config.privileged_state`` the true state's five features (the observations'
    scale)."""
    state = DEFAULT_OBS_SCALE if config.privileged_state else ()
    return (1.0,) * privileged_size + tuple(state)


def make_networks(config: TrainConfig, privileged_size: int = 0):
    """``(actor, critic)``; the critic's input has the `privileged_scale` extra
    features after the observations."""
    scale = history_scale(DEFAULT_OBS_SCALE, config.obs_history, config.action_history)
    actor = Actor(hidden=config.hidden, layer_norm=config.layer_norm, obs_scale=scale)
    critic = Critic(
        hidden=config.hidden,
        layer_norm=config.layer_norm,
        obs_scale=scale + privileged_scale(config, privileged_size),
    )
    return actor, critic


def lr_multiplier(config: TrainConfig, iteration):
    """Learning-rate factor at collection step ``iteration`` (traced int).

    1 without ``config.lr_decay``; with ``lr_decay = (begin, end)`` it falls
    linearly from 1 at iteration ``begin`` to ``config.lr_final_fraction`` at ``end``
    and stays there. A function of the iteration alone, so a resumed or extended run
    follows the same schedule.
    """
    if config.lr_decay is None:
        return jnp.ones((), jnp.float32)
    begin, end = config.lr_decay
    frac = jnp.clip((iteration - begin) / max(end - begin, 1), 0.0, 1.0)
    return (1.0 - (1.0 - config.lr_final_fraction) * frac).astype(jnp.float32)


def make_ddpg(config: TrainConfig, privileged_size: int = 0):
    """``(init, update, act)`` of a DDPG agent with the settings of ``config``.

    ``privileged_size = F > 0`` makes the critic asymmetric: it takes
    ``concat(obs, batch.privileged)`` (the plant features of the transition, the same
    for ``obs`` and ``next_obs``: an episode keeps its plant), the actor ``obs`` alone.
    With ``config.privileged_state`` the critic also sees the true state's features
    (5) after those: ``batch.privileged`` then ends with the state's and
    ``batch.next_privileged`` holds the same for ``next_obs``.

    * ``init(key) -> AgentState``
    * ``update(agent, batch: Transition, key, actor_step=True, lr_scale=1.0) ->
      (agent, metrics)``: one gradient step of the critic, then (when the traced bool
      ``actor_step`` is true: TD3's delayed policy updates, ``config.policy_delay``)
      one of the actor and the soft updates of both targets. ``lr_scale`` multiplies
      both learning rates (the decay of `lr_multiplier`): each network's step is
      Adam's step with the scaled rate. With ``policy_delay == 1`` every update
      is a full one (the paper's DDPG). ``metrics``: critic_loss, actor_loss,
      q_mean, finite (bool: both losses finite; if not, ``agent`` is returned
      unchanged).
    * ``act(actor_params, obs (..., 5)) -> (...,)`` normalised action.
    """
    actor, critic = make_networks(config, privileged_size)
    num_critics = 2 if config.twin_critic else 1
    actor_tx = optax.chain(
        optax.clip_by_global_norm(config.max_grad_norm), optax.adam(config.actor_lr)
    )
    critic_tx = optax.chain(
        optax.clip_by_global_norm(config.max_grad_norm), optax.adam(config.critic_lr)
    )
    q_all = jax.vmap(critic.apply, in_axes=(0, None, None))

    def init(key) -> AgentState:
        ka, kc = jax.random.split(key)
        obs = jnp.zeros((len(actor.obs_scale),), jnp.float32)
        a_params = actor.init(ka, obs)
        extra = len(privileged_scale(config, privileged_size))
        c_obs = jnp.zeros((obs.shape[0] + extra,), jnp.float32)
        c_params = jax.vmap(lambda k: critic.init(k, c_obs, jnp.zeros(())))(
            jax.random.split(kc, num_critics)
        )
        return AgentState(
            actor=a_params,
            critic=c_params,
            target_actor=a_params,
            target_critic=c_params,
            actor_opt=actor_tx.init(a_params),
            critic_opt=critic_tx.init(c_params),
        )

    def act(actor_params, obs):
        return actor.apply(actor_params, obs)

    def scaled(updates, lr_scale):
        # Without a decay the program is left as it was: even a multiplication by 1
        # changes how XLA fuses the Adam step, and so the last bits of training.
        if config.lr_decay is None:
            return updates
        return jax.tree_util.tree_map(lambda u: u * lr_scale, updates)

    def update(agent: AgentState, batch: Transition, key, actor_step=True,
               lr_scale=1.0):
        next_a = actor.apply(agent.target_actor, batch.next_obs)
        if config.target_noise > 0:
            eps = config.target_noise * jax.random.normal(key, next_a.shape)
            eps = jnp.clip(eps, -config.target_noise_clip, config.target_noise_clip)
            next_a = jnp.clip(next_a + eps, -1.0, 1.0)
        def seen(obs, privileged):  # what the critic sees of a state
            if privileged is None:
                return obs
            return jnp.concatenate([obs, privileged], axis=-1)

        next_privileged = (batch.privileged if batch.next_privileged is None
                           else batch.next_privileged)
        q_next = q_all(agent.target_critic, seen(batch.next_obs, next_privileged),
                       next_a)
        gamma = config.gamma if batch.steps is None else config.gamma**batch.steps
        y = critic_target(
            batch.reward, batch.terminated, q_next, gamma, config.reward_scale
        )

        def c_loss(cp):
            q = q_all(cp, seen(batch.obs, batch.privileged), batch.action)
            return td_loss(q, y), q

        (cl, q), cg = jax.value_and_grad(c_loss, has_aux=True)(agent.critic)
        cu, c_opt = critic_tx.update(cg, agent.critic_opt, agent.critic)
        c_new = optax.apply_updates(agent.critic, scaled(cu, lr_scale))
        first = jax.tree_util.tree_map(lambda x: x[0], c_new)

        def a_loss(ap):
            return -jnp.mean(
                critic.apply(first, seen(batch.obs, batch.privileged),
                             actor.apply(ap, batch.obs))
            )

        def actor_part(_):
            al, ag = jax.value_and_grad(a_loss)(agent.actor)
            au, a_opt = actor_tx.update(ag, agent.actor_opt, agent.actor)
            a_new = optax.apply_updates(agent.actor, scaled(au, lr_scale))
            return al, AgentState(
                actor=a_new,
                critic=c_new,
                target_actor=soft_update(agent.target_actor, a_new, config.tau),
                target_critic=soft_update(agent.target_critic, c_new, config.tau),
                actor_opt=a_opt,
                critic_opt=c_opt,
            )

        def critic_only(_):
            return jnp.zeros((), cl.dtype), agent.replace(
                critic=c_new, critic_opt=c_opt
            )

        if config.policy_delay == 1:
            al, new = actor_part(None)
        else:
            al, new = jax.lax.cond(actor_step, actor_part, critic_only, None)
        finite = jnp.isfinite(cl) & jnp.isfinite(al)
        new = jax.tree_util.tree_map(lambda n, o: jnp.where(finite, n, o), new, agent)
        return new, dict(
            critic_loss=cl, actor_loss=al, q_mean=jnp.mean(q), finite=finite
        )

    return init, update, act
