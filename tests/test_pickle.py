"""Every public pytree survives pickle, copy.copy, copy.deepcopy and a jax.tree_util
flatten/unflatten round trip with the same leaves and the same tree structure (so a
restored controller hits the same jit cache and acts the same)."""

import copy
import pickle

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxpole.controllers import (
    make_constant,
    make_filtered,
    make_friction_compensation,
    make_linear_feedback,
    make_lqr,
    make_swing_up,
    make_switching,
    model_based_from_params,
)
from jaxpole.evaluate import EpisodeMetrics
from jaxpole.params import CartPoleParams, ParamRanges, sample_params, table3_ranges
from jaxpole.plant import Realism, paper_sensor_noise
from jaxpole.simulate import simulate

K_PAPER = np.array([-4.4721, -6.3036, -49.6229, -10.8670])
XI = np.array([1.18, 0.0264, 0.007744])
KEY = jax.random.PRNGKey(0)


def _objects():
    plants = sample_params(KEY, n=3)
    swing = make_swing_up(XI, f_max=2.0)
    bal = make_lqr(K_PAPER)
    rollout = simulate(CartPoleParams(), make_lqr(K_PAPER), jnp.array([0, 0, 0.1, 0.0]),
                       KEY, n_steps=5)
    return {
        "params": CartPoleParams(),
        "params_batch": plants,
        "param_ranges": table3_ranges(),
        "param_ranges_custom": ParamRanges({"cart_mass": (1.0, 1.2)},
                                           uniform_inertia=False),
        "realism": paper_sensor_noise(),
        "realism_delay": Realism(noise_std=jnp.full(4, 0.01), delay_steps=2),
        "constant": make_constant(1.5),
        "linear_feedback": make_linear_feedback(K_PAPER),
        "lqr": bal,
        "swing_up": swing,
        "switching": make_switching(swing, bal, latch=True),
        "friction": make_friction_compensation(bal, 2.0, 4.0, u_rest=0.1),
        "model_based": model_based_from_params(CartPoleParams()),
        "model_based_batch": model_based_from_params(plants),
        "filtered": make_filtered(make_lqr(K_PAPER), CartPoleParams(),
                                  paper_sensor_noise()),
        "rollout": rollout,
        "episode_metrics": EpisodeMetrics(
            success=jnp.array([True, False]), time_to_upright=jnp.array([1.0, jnp.inf]),
            max_abs_x=jnp.array([0.1, 0.3]), final_angle_error=jnp.array([0.0, 3.1]),
            effort=jnp.array([2.0, 5.0]), saturation_time=jnp.zeros(2),
            failure=jnp.array([0, 1], jnp.int32)),
    }


OBJECTS = _objects()


def _same(a, b):
    la, ta = jax.tree_util.tree_flatten(a)
    lb, tb = jax.tree_util.tree_flatten(b)
    assert ta == tb, (ta, tb)
    assert type(a) is type(b)
    for x, y in zip(la, lb, strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
        assert np.asarray(x).dtype == np.asarray(y).dtype


@pytest.mark.parametrize("name", sorted(OBJECTS))
@pytest.mark.parametrize("how", ["pickle", "copy", "deepcopy", "tree_util"])
def test_round_trip(name, how):
    obj = OBJECTS[name]
    if how == "pickle":
        restored = pickle.loads(pickle.dumps(obj))
    elif how == "copy":
        restored = copy.copy(obj)
    elif how == "deepcopy":
        restored = copy.deepcopy(obj)
    else:
        leaves, tree = jax.tree_util.tree_flatten(obj)
        restored = jax.tree_util.tree_unflatten(tree, leaves)
    _same(obj, restored)


def test_restored_params_stay_immutable_and_valid():
    p = pickle.loads(pickle.dumps(CartPoleParams(cart_mass=1.5)))
    assert float(p.cart_mass) == 1.5
    with pytest.raises(Exception, match="immutable"):
        p.cart_mass = 2.0
    assert p.replace(pole_mass=0.2).pole_mass == 0.2
    # a deep copy is independent of its original's arrays
    batch = OBJECTS["params_batch"]
    assert copy.deepcopy(batch).cart_mass is not batch.cart_mass


@pytest.mark.parametrize("name", ["model_based", "filtered", "switching"])
def test_unpickled_controller_acts_the_same(name):
    ctrl = OBJECTS[name]
    restored = pickle.loads(pickle.dumps(ctrl))
    s0 = jnp.array([0.0, 0.0, 0.15, 0.0])

    @jax.jit
    def run(c):
        return simulate(CartPoleParams(), c, s0, KEY, n_steps=20).states

    before = run(ctrl)
    size = run._cache_size()
    np.testing.assert_array_equal(run(restored), before)
    assert run._cache_size() == size  # same structure: no retrace


def test_shipped_policy_pickles():
    from jaxpole.rl import load_policy

    for sensors in (None, paper_sensor_noise()):
        pol = load_policy(sensors=sensors)
        for restored in (pickle.loads(pickle.dumps(pol)), copy.deepcopy(pol)):
            _same(pol, restored)


@pytest.mark.parametrize("how", ["pickle", "deepcopy"])
def test_gymnasium_envs_pickle_and_continue_the_episode_bit_for_bit(how):
    pytest.importorskip("gymnasium")
    from jaxpole.env import gymnasium as G

    def restore(env):
        if how == "pickle":
            return pickle.loads(pickle.dumps(env))
        return copy.deepcopy(env)

    env = G.CartPoleEnv("swingup")  # with observation noise: the key must travel
    fresh = restore(env)  # before reset too
    assert fresh._state is None
    env.reset(seed=3)
    for _ in range(2):
        env.step(np.array([0.4], np.float32))
    twin = restore(env)
    for _ in range(3):
        a = env.step(np.array([-0.2], np.float32))
        b = twin.step(np.array([-0.2], np.float32))
        np.testing.assert_array_equal(a[0], b[0])
        assert a[1:4] == b[1:4] and a[4] == b[4]
    # the Gymnasium generator travels too: the next reset is the same
    np.testing.assert_array_equal(env.reset()[0], twin.reset()[0])

    venv = G.CartPoleVectorEnv(num_envs=3, task="balance")
    venv.reset(seed=5)
    vtwin = restore(venv)
    act = np.linspace(-1, 1, 3, dtype=np.float32)[:, None]
    for _ in range(2):
        a, b = venv.step(act), vtwin.step(act)
        for x, y in zip(a[:4], b[:4], strict=True):
            np.testing.assert_array_equal(x, y)
