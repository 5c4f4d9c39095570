"""The cases of the two-process test: each batched function of `jaxpole.distributed`
on small inputs, and the same computed in one process by the plain calls.

`make_inputs` builds the inputs (NumPy, saved to an ``.npz`` the workers read);
`run_cases(dist, data)` runs them through ``jaxpole.distributed`` (on the global mesh
of however many processes joined); `reference(data)` runs them without it.
Batch sizes are odd on purpose, so two processes need ``pad=True``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

GAIN = np.array([-4.4721, -6.3036, -49.6229, -10.8670])
EVAL = dict(duration=5.0, dt=0.05)
N_PLANTS, N_EXPERIMENTS, N_SEEDS = 5, 3, 3
CASES = ("evaluate", "train", "friction", "inertial")
FRICTION = dict(n_iter=10)


def make_inputs(cases=CASES) -> dict:
    from jaxpole.params import sample_params

    plants = sample_params(jax.random.key(0), n=N_PLANTS)
    rng = np.random.default_rng(0)
    states0 = np.zeros((N_PLANTS, 4), np.float32)
    states0[:, 2] = rng.uniform(-0.2, 0.2, N_PLANTS)
    data = {f"plant_{k}": np.asarray(v) for k, v in plants.asdict().items()}
    data.update(states0=states0, seeds=np.asarray(jax.random.key_data(
        jax.random.split(jax.random.key(3), N_SEEDS))))
    if "friction" in cases or "inertial" in cases:
        from jaxpole.sysid import PAPER_PUSH_FORCES, push_experiment, swing_experiment

        rigs = sample_params(jax.random.key(1), n=N_EXPERIMENTS)
        keys = jax.random.split(jax.random.key(2), N_EXPERIMENTS)
        forces = jnp.array(PAPER_PUSH_FORCES[:3])
        pushes = jax.jit(jax.vmap(
            lambda p, k: push_experiment(p, forces, k, n_steps=60)))(rigs, keys)
        swings = jax.jit(jax.vmap(
            lambda p, k: swing_experiment(p, k, n_samples=80)))(rigs, keys)
        data.update(
            push_t=pushes.t, push_x=pushes.x, push_force=pushes.force,
            push_mask=pushes.mask, push_theta=pushes.theta,
            swing_t=swings.t, swing_states=swings.measured, swing_force=swings.force,
        )
    return {k: np.asarray(v) for k, v in data.items()}


def _plants(data):
    from jaxpole.params import CartPoleParams

    return CartPoleParams(**{k[6:]: jnp.asarray(v) for k, v in data.items()
                             if k.startswith("plant_")})


def toy_train(key):
    """A stand-in for ``make_train(config).train``: 30 steps of gradient descent on
    a least-squares problem drawn from ``key``; returns ``(weights, loss curve)``."""
    ka, kb = jax.random.split(key)
    a = jax.random.normal(ka, (16, 3))
    b = jax.random.normal(kb, (16,))

    def loss(w):
        return jnp.mean((a @ w - b) ** 2)

    def body(w, _):
        value, g = jax.value_and_grad(loss)(w)
        return w - 0.1 * g, value

    return jax.lax.scan(body, jnp.zeros(3), None, length=30)


def _flat(prefix, tree) -> dict:
    leaves = jax.tree_util.tree_leaves(tree)
    return {f"{prefix}_{i}": np.asarray(x) for i, x in enumerate(leaves)}


def run_cases(dist, data, cases=CASES) -> dict:
    """The ``cases`` through ``dist`` (the `jaxpole.distributed` module)."""
    from jaxpole.controllers.base import make_linear_feedback

    out = {}
    if "evaluate" in cases:
        metrics = dist.evaluate(make_linear_feedback(GAIN), _plants(data),
                                jax.random.key(7), states0=data["states0"],
                                pad=True, **EVAL)
        out.update(_flat("evaluate", metrics))
    if "train" in cases:
        keys = jax.random.wrap_key_data(jnp.asarray(data["seeds"]))
        out.update(_flat("train", dist.train_seeds(toy_train, keys, pad=True)))
    if "friction" in cases:
        fr = dist.identify_friction_batch(
            data["push_t"], data["push_x"], data["push_force"], data["push_mask"],
            data["push_theta"], pad=True, **FRICTION)
        out.update(_flat("friction", fr))
    if "inertial" in cases:
        inertial = dist.identify_inertial_batch(
            data["swing_t"], data["swing_states"], data["swing_force"], pad=True)
        out.update(_flat("inertial", inertial))
    return out


def reference(data, cases=CASES) -> dict:
    """The same, in one process, by the plain calls (no `jaxpole.distributed`)."""
    from jaxpole.controllers.base import make_linear_feedback
    from jaxpole.evaluate import evaluate
    from jaxpole.sysid import identify_friction_arrays, identify_inertial_arrays

    out = {}
    if "evaluate" in cases:
        metrics = evaluate(make_linear_feedback(GAIN), _plants(data),
                           jax.random.key(7), states0=data["states0"], **EVAL)
        out.update(_flat("evaluate", metrics))
    if "train" in cases:
        keys = jax.random.wrap_key_data(jnp.asarray(data["seeds"]))
        out.update(_flat("train", jax.jit(jax.vmap(toy_train))(keys)))
    if "friction" in cases:
        fr = jax.jit(jax.vmap(lambda *a: identify_friction_arrays(*a, **FRICTION)))(
            data["push_t"], data["push_x"], data["push_force"], data["push_mask"],
            data["push_theta"])
        out.update(_flat("friction", fr))
    if "inertial" in cases:
        inertial = jax.jit(jax.vmap(identify_inertial_arrays))(
            data["swing_t"], data["swing_states"], data["swing_force"])
        out.update(_flat("inertial", inertial))
    return out
