"""Greedy validation during training, for keeping the best actor of a run.

DDPG policies do not improve monotonically: a swing-up actor that holds the pole on
95 % of plants at one chunk can hold it on 78 % a few thousand updates later. With
``TrainConfig.validation_plants = V > 0`` the trainer scores the current actor after
every chunk, *without* exploration noise, on a fixed validation set and keeps the best
one (`jaxpole.rl.train`): the exported policy is the best actor seen, not merely the
last.

The validation set is V plants drawn from Table 3 with the key
``config.validation_seed`` (the same for every training seed, and different from the
key of the final scoring in `jaxpole.rl.evaluation`, 123). Each episode runs the actor
alone through `jaxpole.simulate.simulate_batch` and is scored by
`jaxpole.evaluate.episode_metrics` (the success definition of `jaxpole.evaluate`:
upright within 0.1 rad for the last 5 s, never at the rail), without sensor noise
(``validation_sensing="none"``), or with the paper's noise (variance 0.01 on every
measured state) seen through the extended Kalman filter on the nominal plant
(``"paper_ekf"``, `jaxpole.controllers.make_filtered`; the noise draws are fixed by
the validation key, so every candidate sees the same noise):

* swing-up: 20 s from the hanging pole at rest;
* balance: 10 s from states drawn uniformly in x (-0.03, 0.03) m,
  x_dot (-0.2, 0.2) m/s, theta (-0.17, 0.17) rad, theta_dot (-1, 1) rad/s (where the
  composite hands over to the balancing agent).

The validation uses its own fixed key, never the training key, so a run with
validation trains exactly the same networks as one without it.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxpole.controllers.observer import make_filtered
from jaxpole.evaluate import episode_metrics, hanging_states
from jaxpole.params import nominal, sample_params
from jaxpole.plant import paper_sensor_noise
from jaxpole.rl.config import TrainConfig
from jaxpole.rl.networks import DEFAULT_OBS_SCALE
from jaxpole.rl.policy import (
    controller_from_files,
    make_composite,
    make_policy_controller,
)
from jaxpole.simulate import simulate_batch

DT = 0.01  # [s] simulation step of the validation rollouts (as jaxpole.evaluate)
SECONDS = {"swingup": 20.0, "balance": 10.0}
# Half-widths of the balance validation start states [m, m/s, rad, rad/s].
BALANCE_STARTS = (0.03, 0.2, 0.17, 1.0)


def validation_set(config: TrainConfig):
    """``(plants, states0, keys)`` of the validation episodes of ``config``."""
    n = config.validation_plants
    k_plants, k_states, k_eps = jax.random.split(
        jax.random.key(config.validation_seed), 3
    )
    plants = sample_params(k_plants, n=n)
    if config.task == "swingup":
        states0 = hanging_states(n, jnp.float32)
    else:
        u = jax.random.uniform(k_states, (n, 4), minval=-1.0, maxval=1.0)
        states0 = u * jnp.asarray(BALANCE_STARTS, jnp.float32)
    return plants, states0, jax.random.split(k_eps, n)


def make_validation(config: TrainConfig):
    """``score(actor_params) -> success rate`` in [0, 1] (traceable, jittable and
    vmappable over actors), or None when ``config.validation_plants == 0``."""
    if config.validation_plants == 0:
        return None
    plants, states0, keys = validation_set(config)
    n_steps = int(round(SECONDS[config.task] / DT))
    realism = paper_sensor_noise() if config.validation_sensing == "paper_ekf" else None

    def score(actor_params) -> jax.Array:
        ctrl = make_policy_controller(
            actor_params,
            hidden=config.hidden,
            layer_norm=config.layer_norm,
            obs_scale=DEFAULT_OBS_SCALE,
            force_limit=plants.force_limit[0],
            period=config.dt,
            history=config.obs_history,
            actions=config.action_history,
            friction=config.action_friction,
        )
        if config.handover is not None:
            ctrl = make_composite(
                ctrl, controller_from_files(config.handover), config.handover_threshold
            )
        if realism is not None:
            ctrl = make_filtered(ctrl, nominal(), realism)
        rollouts = simulate_batch(
            plants, ctrl, states0, keys, n_steps=n_steps, dt=DT,
            record_observations=False, realism=realism,
        )
        metrics = jax.vmap(lambda r, p: episode_metrics(r, p, DT))(rollouts, plants)
        return jnp.mean(metrics.success.astype(jnp.float32))

    return score
