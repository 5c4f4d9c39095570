"""Greedy validation of an actor, for the optional keep-best rule of the driver.

DDPG policies need not improve monotonically. `jaxpole.rl.driver.run_training` with
``keep_best=KeepBest(plants=V)`` scores the current actor after every chunk,
*without* exploration noise, on a fixed validation set, and exports the best actor
seen beside the last one. This is an option: the shipped recipe exports its last
actor.

The validation set is V plants drawn from Table 3 with the key `VALIDATION_SEED`
(2024; the same for every training seed, and not the key of the final scoring in
`jaxpole.rl.evaluation`, 123). Each episode runs the actor (behind the run's frozen
balancer where it trains with one) through `jaxpole.simulate.simulate_batch` and is
scored by `jaxpole.evaluate.episode_metrics` (upright within 0.1 rad for the last
5 s, never at the rail), without sensor noise (``sensing="none"``), with the rig's
encoders (``"lab"``, `jaxpole.plant.lab_sensing`), or with the paper's noise
seen through the extended Kalman filter on the nominal plant (``"paper_ekf"``,
`jaxpole.controllers.make_filtered`); the noise draws are fixed by the validation
key:

* swing-up: 20 s from the hanging pole at rest;
* balance: 10 s from states drawn uniformly in x (-0.03, 0.03) m,
  x_dot (-0.2, 0.2) m/s, theta (-0.17, 0.17) rad, theta_dot (-1, 1) rad/s (where the
  composite hands over to the balancing agent).

The validation runs on the host between chunks with its own key: a run with
validation trains exactly the same networks as one without it.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxpole.controller import SWITCH_ANGLE
from jaxpole.controllers.observer import make_filtered
from jaxpole.evaluate import episode_metrics, hanging_states
from jaxpole.params import nominal, sample_params
from jaxpole.plant import SAMPLE_PERIOD, lab_sensing, paper_sensor_noise
from jaxpole.rl.networks import DEFAULT_OBS_SCALE
from jaxpole.rl.policy import make_composite, make_policy_controller
from jaxpole.simulate import simulate_batch

DT = SAMPLE_PERIOD  # [s] step of the validation rollouts (as jaxpole.evaluate)
SECONDS = {"swingup": 20.0, "balance": 10.0}
# Half-widths of the balance validation start states [m, m/s, rad, rad/s].
BALANCE_STARTS = (0.03, 0.2, SWITCH_ANGLE, 1.0)


VALIDATION_SENSING = ("none", "lab", "paper_ekf")
VALIDATION_SEED = 2024


def validation_set(task: str, plants: int, seed: int = VALIDATION_SEED):
    """``(plants, states0, keys)`` of the validation episodes of ``task``."""
    n = plants
    k_plants, k_states, k_eps = jax.random.split(jax.random.key(seed), 3)
    table3 = sample_params(k_plants, n=n)
    if task == "swingup":
        states0 = hanging_states(n, jnp.float32)
    else:
        u = jax.random.uniform(k_states, (n, 4), minval=-1.0, maxval=1.0)
        states0 = u * jnp.asarray(BALANCE_STARTS, jnp.float32)
    return table3, states0, jax.random.split(k_eps, n)


def make_validation(config, plants: int = 512, sensing: str = "none",
                    seed: int = VALIDATION_SEED, balancer=None):
    """``score(actor_params, env_params=None) -> success rate`` in [0, 1] of an
    actor of ``config`` (a `TrainConfig`: task, architecture, history) on
    ``plants`` validation plants (traceable, jittable and vmappable over actors).
    With a ``balancer`` (a `jaxpole.rl.envs.Balancer`, the run's hand-over) the
    actor is scored in the composite behind it; ``env_params`` with ``weights``
    (a `jaxpole.env.HandoverParams`, e.g. the run's ``state.env_params``)
    replaces its weights by those, the balancer the run trains behind at that
    moment."""
    if sensing not in VALIDATION_SENSING:
        raise ValueError(f"validation sensing must be one of {VALIDATION_SENSING}, "
                         f"got {sensing!r}")
    if not isinstance(plants, int) or isinstance(plants, bool) or plants < 1:
        raise ValueError(f"validation plants must be an int >= 1, got {plants!r}")
    table3, states0, keys = validation_set(config.task, plants, seed)
    n_steps = int(round(SECONDS[config.task] / DT))
    realism = {"none": None, "lab": lab_sensing(),
               "paper_ekf": paper_sensor_noise()}[sensing]
    if balancer is not None:
        balancer = balancer.controller()

    def score(actor_params, env_params=None) -> jax.Array:
        behind = balancer
        weights = getattr(env_params, "weights", None)
        if behind is not None and weights is not None:
            behind = behind.replace(data=behind.data.replace(actor=weights))
        ctrl = make_policy_controller(
            actor_params, hidden=config.hidden, layer_norm=config.layer_norm,
            obs_scale=DEFAULT_OBS_SCALE, force_limit=table3.force_limit[0],
            history=config.env.obs_history,
        )
        if behind is not None:
            ctrl = make_composite(ctrl, behind, SWITCH_ANGLE)
        if sensing == "paper_ekf":
            ctrl = make_filtered(ctrl, nominal(), realism)
        rollouts = simulate_batch(
            table3, ctrl, states0, keys, n_steps=n_steps, dt=DT,
            record_observations=False, realism=realism,
        )
        metrics = jax.vmap(lambda r, p: episode_metrics(r, p, DT))(rollouts, table3)
        return jnp.mean(metrics.success.astype(jnp.float32))

    return score
