"""The exported actor's weight average (`TrainConfig.actor_average`,
`jaxpole.rl.train.exported_actor`) against the mean of the actors recorded iteration
by iteration, and the training plant's integration step (`EnvConfig.substeps`)
against the independent NumPy plant."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxpole.rl.config import EnvConfig, TrainConfig
from jaxpole.rl.envs import make_env
from jaxpole.rl.train import exported_actor, make_train
from jaxpole.testing import numpy_plant as npl

# one collection step per chunk, so the test sees the actor after every iteration
CFG = dict(num_envs=8, iterations=12, chunk_iterations=1, warmup_steps=16,
           buffer_size=512, batch_size=16, updates_per_step=2, hidden=(8, 8))


def _actors_per_iteration(config):
    tr = make_train(config)
    ts = jax.jit(tr.init)(jax.random.key(3))
    chunk = jax.jit(tr.chunk)
    actors, exported = [], []
    for _ in range(config.iterations):
        ts, _ = chunk(ts)
        actors.append(jax.device_get(ts.agent.actor))
        exported.append(jax.device_get(exported_actor(ts)))
    return ts, actors, exported


@pytest.fixture(scope="module")
def averaged():
    return _actors_per_iteration(TrainConfig(**CFG, actor_average=0.25))


def test_exported_actor_is_the_mean_of_the_last_iterations_actors(averaged):
    ts, actors, exported = averaged
    # the last round(12 * 0.25) = 3 iterations (9, 10, 11) are averaged
    assert float(ts.average.start) == 9.0 and float(ts.average.count) == 3.0
    mean = jax.tree_util.tree_map(lambda *xs: np.mean(np.stack(xs), axis=0),
                                  *actors[9:])
    jax.tree_util.tree_map(
        lambda a, b: np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-7),
        exported[-1], mean)
    # before the averaging starts the exported actor is the actor itself, and the
    # actor moved over the averaged iterations (so the mean is not any one of them)
    for got, actor in zip(exported[:9], actors[:9], strict=True):
        assert all(np.array_equal(a, b) for a, b in zip(
            jax.tree_util.tree_leaves(got), jax.tree_util.tree_leaves(actor),
            strict=True))
    first, last = (jax.tree_util.tree_leaves(a)[0] for a in (actors[9], actors[11]))
    assert not np.array_equal(first, last)


@pytest.mark.slow  # a second program; make test-all
def test_the_average_observes_training_without_changing_it(averaged):
    ts, actors, _ = averaged
    plain, plain_actors, plain_exported = _actors_per_iteration(TrainConfig(**CFG))
    assert plain.average is None
    for a, b in zip(jax.tree_util.tree_leaves(ts.agent),
                    jax.tree_util.tree_leaves(plain.agent), strict=True):
        assert np.array_equal(a, b)
    for a, b in zip(jax.tree_util.tree_leaves(plain_exported[-1]),
                    jax.tree_util.tree_leaves(plain_actors[-1]), strict=True):
        assert np.array_equal(a, b)


def test_exported_actor_of_stacked_seeds_is_each_seeds(averaged):
    """Seeds stacked along a leading axis (a vmapped run, a checkpoint of several
    seeds): each seed's exported actor is its own, whether or not its average has
    started."""
    ts, _, exported = averaged
    not_yet = ts.replace(average=ts.average.replace(count=jnp.float32(0.0)))
    stacked = jax.tree_util.tree_map(lambda a, b: jnp.stack([a, b]), ts, not_yet)
    both = exported_actor(stacked)
    for i, want in enumerate((exported[-1], jax.device_get(ts.agent.actor))):
        for a, b in zip(jax.tree_util.tree_leaves(want),
                        jax.tree_util.tree_leaves(both), strict=True):
            assert np.array_equal(a, np.asarray(b[i]))


@pytest.mark.parametrize("bad", [-0.1, 1.5, float("nan"), True])
def test_actor_average_outside_a_fraction_is_refused(bad):
    with pytest.raises(ValueError, match="actor_average"):
        TrainConfig(**CFG, actor_average=bad)


@pytest.mark.parametrize("bad", [0, -2, 1.5, True])
def test_substeps_below_one_or_not_an_int_is_refused(bad):
    with pytest.raises(ValueError, match="substeps"):
        EnvConfig(substeps=bad)


@pytest.mark.parametrize("substeps", [2, 20])
def test_training_plant_integrates_at_its_substep_as_the_numpy_plant(substeps):
    """One 20 ms control step of the training env with ``substeps`` RK4 steps
    equals ``substeps`` RK4 steps of the independent NumPy plant (exact friction;
    the cart moves throughout, so the stick-slip law is the sign law)."""
    env, params = make_env("swingup", EnvConfig(noise_variance=0.0,
                                                substeps=substeps))
    _, state = env.reset(jax.random.key(0), params)
    start = jnp.array([0.05, 0.4, 2.5, -1.0])
    state = state.replace(state=start.astype(state.state.dtype))  # the bare core
    force = 1.5
    _, _, _, _, _, info = env.step(jax.random.key(1), state, jnp.float32(force),
                                   params)
    plant = state.plant
    p = {k: float(v) for k, v in plant.asdict().items()}
    # the plant after each sub-step: substeps RK4 steps of 0.02 / substeps s
    h = 0.02 / substeps
    want = [npl.rk4(p, np.asarray(start, np.float64), force, k * h, friction="exact",
                    n=k) for k in range(1, substeps + 1)]
    got = np.asarray(info["substates"])
    assert got.shape == (substeps, 4)
    np.testing.assert_allclose(got, np.stack(want), rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(np.asarray(info["final_state"]), want[-1],
                               rtol=1e-4, atol=1e-5)


@pytest.mark.slow  # three driver runs; make test-all
def test_a_resumed_run_averages_as_the_uninterrupted_one(tmp_path):
    """A run killed inside its averaging window and resumed exports the same
    weights as the run that was never interrupted; a run that grows on resume
    moves its window to the new end and averages afresh."""
    from jaxpole.rl import driver
    from jaxpole.rl.driver import TrainingRun, run_training

    config = TrainConfig(**CFG, actor_average=0.25)  # the fixture's program
    whole, cut = str(tmp_path / "whole"), str(tmp_path / "cut")
    quiet = dict(progress=False, checkpoint_every=5)
    run_training(config, [0], whole, **quiet)
    with TrainingRun(config, [0], cut, **quiet) as run:  # killed at 10 of 12
        for _ in range(10):
            run.step()
    run_training(config, [0], cut, resume=True, **quiet)

    def weights(out):
        with np.load(f"{out}/policy_seed0/swingup.npz") as z:
            return {k: z[k] for k in z.files}

    a, b = weights(whole), weights(cut)
    assert a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)

    ts = jax.jit(make_train(config).init)(jax.random.key(0))
    ts = ts.replace(iteration=jnp.int32(11), average=ts.average.replace(
        count=jnp.float32(2.0)))
    grown = driver._schedule_to(ts, config.replace(iterations=24))
    assert float(grown.average.start) == 18.0 and float(grown.average.count) == 0.0
    same = driver._schedule_to(ts, config)
    assert float(same.average.start) == 9.0 and float(same.average.count) == 2.0
