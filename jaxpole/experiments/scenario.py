"""The study's scenario: the rig, its two weeks, and how its sensors and trials look.

The paper ran each controller ten times on one real rig in week 1 and again a week later
after the slider's friction had changed (Sec. 5.4, Tables 4-5). It gives no figures for
that change; we take the Table 3 nominal plant as week 1 and raise the friction for
week 2 by ``WEEK2_COULOMB_FACTOR`` and ``WEEK2_VISCOUS_FACTOR`` (documented choices,
inside Table 3's randomisation ranges, so the RL agent has seen such plants).

A "trial" is one 20 s episode from the hanging pole with a small random initial cart
position and velocity (Sec. 5.3.1's ranges) and its own sensor-noise draw.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from jaxpole.params import CartPoleParams
from jaxpole.plant import Realism, sensing

WEEK2_COULOMB_FACTOR = 1.25  # F_c 2.04 -> 2.55 N (Table 3 allows up to 2.64)
WEEK2_VISCOUS_FACTOR = 1.2  # k 4.26 -> 5.11 N s/m (Table 3 allows up to 5.26)


def week1_plant() -> CartPoleParams:
    """The rig in week 1: the paper's nominal plant (Table 3, uniform pole)."""
    return CartPoleParams()


def week2_plant() -> CartPoleParams:
    """The rig a week later: the same masses, the slider's friction has grown."""
    p = week1_plant()
    return p.replace(
        coulomb_friction=p.coulomb_friction * WEEK2_COULOMB_FACTOR,
        viscous_friction=p.viscous_friction * WEEK2_VISCOUS_FACTOR,
    )


# The third condition: the paper's noise, with an extended Kalman filter on the
# controller's model in front of it (`jaxpole.controllers.make_filtered`).
FILTERED = "paper_noise_ekf"


def sensing_conditions() -> dict[str, Realism]:
    """The two raw sensing conditions every controller is scored under (the study adds
    `FILTERED`: the paper noise seen through a filter)."""
    return {"lab": sensing("lab"), "paper_noise": sensing("paper")}


@struct.dataclass
class Trials:
    """``n`` trials on one plant: the plant broadcast, initial states, keys."""

    params: CartPoleParams
    states0: jax.Array
    key: jax.Array


def head(trials: Trials, n: int) -> Trials:
    """The first ``n`` of ``trials``: their plants and initial states, and the same
    run key. ``n`` in [1, number of trials]."""
    total = trials.states0.shape[0]
    if not 1 <= n <= total:
        raise ValueError(f"head: n = {n} must be in [1, {total}] (the trials' count)")
    return trials.replace(params=jax.tree.map(lambda a: a[:n], trials.params),
                          states0=trials.states0[:n])


def trials(plant: CartPoleParams, n: int, key: jax.Array) -> Trials:
    """``n`` trials from the hanging pole, cart position in (-0.03, 0.03) m and velocity
    in (-0.2, 0.2) m/s (Sec. 5.3.1)."""
    k_x, k_v, k_run = jax.random.split(key, 3)
    x0 = jax.random.uniform(k_x, (n,), minval=-0.03, maxval=0.03)
    v0 = jax.random.uniform(k_v, (n,), minval=-0.2, maxval=0.2)
    states0 = jnp.stack([x0, v0, jnp.full((n,), jnp.pi), jnp.zeros((n,))], axis=1)
    return Trials(params=plant.broadcast(n), states0=states0, key=k_run)
