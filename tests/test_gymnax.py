"""The gymnax face `jaxpole.env.gymnax`: a generic rollout written only against
gymnax's interface, a PureJaxRL-style PPO loop training a few updates on it with no
adapter code, the action units, ``info`` entries, and pickle / deepcopy / tree round
trips of every public pytree of `jaxpole.env`."""

import copy
import pickle

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

gymnax = pytest.importorskip("gymnax")

from jaxpole import env as E  # noqa: E402
from jaxpole.env.gymnax import GymnaxCartPole  # noqa: E402


def generic_rollout(env, params, key, n_envs=4, n_steps=30):
    """Random actions from the action space; only gymnax's documented interface."""
    k_reset, k_run = jax.random.split(key)
    obs, state = jax.vmap(env.reset, in_axes=(0, None))(
        jax.random.split(k_reset, n_envs), params)
    space = env.action_space(params)

    def body(carry, k):
        obs, state = carry
        ka, ks = jax.random.split(k)
        action = jax.vmap(space.sample)(jax.random.split(ka, n_envs))
        obs, state, reward, terminated, truncated, info = jax.vmap(
            env.step, in_axes=(0, 0, 0, None))(
            jax.random.split(ks, n_envs), state, action, params)
        return (obs, state), (obs, reward, terminated, truncated,
                              info["final_observation"], info["discount"])

    _, out = jax.lax.scan(body, (obs, state), jax.random.split(k_run, n_steps))
    return obs, out


@pytest.mark.parametrize("env_id", ["CartPoleSwingUp-v0", "CartPoleBalance-v0"])
def test_generic_gymnax_rollout(env_id):
    env, params = E.make(env_id, episode_seconds=0.4)
    assert isinstance(env, gymnax.environments.environment.Environment)
    assert env.name == env_id and env.num_actions == 1
    assert params.max_steps_in_episode == 20
    obs0, (obs, reward, term, trunc, final, discount) = jax.jit(
        generic_rollout, static_argnums=0)(env, params, jax.random.key(0))
    ospace = env.observation_space(params)
    assert obs.shape == (30, 4) + ospace.shape and obs.dtype == ospace.dtype
    assert bool(jnp.all(jax.vmap(jax.vmap(ospace.contains))(obs)))
    assert np.all(np.isfinite(obs)) and np.all(np.isfinite(reward))
    np.testing.assert_array_equal(discount, 1.0 - term)
    done = np.asarray(term | trunc)
    assert done.any()  # 20-step episodes within 30 steps
    assert not np.any(np.asarray(term & trunc))
    # obs equals the final observation except where an episode ended
    same = np.all(np.asarray(obs) == np.asarray(final), axis=-1)
    np.testing.assert_array_equal(same, ~done)


def test_action_units_and_gymnax_info():
    unit = GymnaxCartPole(E.CartPole("swingup"), noise_variance=0.0)
    newton = GymnaxCartPole(E.CartPole("swingup"), action="newton",
                            noise_variance=0.0)
    p = unit.default_params
    assert newton.action_space(p).high == 6.0 and unit.action_space(p).high == 1.0
    key = jax.random.key(1)
    _, s = unit.reset(key, p)
    a = unit.step(key, s, jnp.array([0.5]), p)
    b = newton.step(key, s, jnp.array([3.0]), p)
    np.testing.assert_allclose(a[0], b[0], rtol=1e-6)
    assert float(a[5]["force"]) == 3.0
    c = unit.step(key, s, jnp.array([4.0]), p)  # clipped to [-1, 1]: 6 N
    assert float(c[5]["force"]) == 6.0
    # exact observations: the core's features
    _, core_state = E.CartPole("swingup").reset(jax.random.split(key)[0], p.env)
    np.testing.assert_allclose(a[1].env_state.plant.cart_mass,
                               core_state.plant.cart_mass, rtol=1e-6)
    # noise is a traced param: one jit, noise on and off
    step = jax.jit(unit.step)
    o0 = step(key, s, jnp.array([0.5]), p)[0]
    o1 = step(key, s, jnp.array([0.5]), p.replace(noise_variance=jnp.full(5, 0.01)))[0]
    assert 0.01 < float(jnp.abs(o1 - o0).max()) < 1.0
    # termination on the rail: discount 0, gymnax's terminated flag
    st = s.replace(env_state=s.env_state.replace(
        state=jnp.array([0.199, 1.0, 3.0, 0.0])))
    *_, term, trunc, info = unit.step(key, st, jnp.array([1.0]), p)
    assert bool(term) and float(info["discount"]) == 0.0 and bool(info["terminated"])
    assert bool(unit.is_terminated(st.replace(env_state=st.env_state.replace(
        state=jnp.array([0.25, 0.0, 0.0, 0.0]))), p))
    with pytest.raises(ValueError, match="unknown environment"):
        E.make("CartPole-v1")
    with pytest.raises(ValueError, match="action must be one of"):
        GymnaxCartPole(action="volts")
    with pytest.raises(ValueError, match="action must be one force"):
        unit.step(key, s, jnp.zeros(2), p)


def _ppo(env, params, key, n_envs=8, n_steps=16, n_updates=3):
    """A minimal PureJaxRL-style PPO (Gaussian linear policy, linear value): only
    gymnax's interface, no adapter. Returns the losses and the first/last params."""
    obs_size = env.observation_space(params).shape[0]
    low, high = env.action_space(params).low, env.action_space(params).high
    k_init, k_run = jax.random.split(key)
    theta = {"w": 0.01 * jax.random.normal(k_init, (obs_size,)), "b": jnp.zeros(()),
             "log_std": jnp.zeros(()), "v": jnp.zeros(obs_size), "vb": jnp.zeros(())}
    opt = optax.adam(3e-3)

    def logp(th, obs, a):
        mu = obs @ th["w"] + th["b"]
        return -0.5 * ((a - mu) / jnp.exp(th["log_std"])) ** 2 - th["log_std"]

    def loss(th, obs, a, old_logp, adv, ret):
        ratio = jnp.exp(logp(th, obs, a) - old_logp)
        clipped = jnp.clip(ratio, 0.8, 1.2)
        pg = -jnp.mean(jnp.minimum(ratio * adv, clipped * adv))
        value = obs @ th["v"] + th["vb"]
        return pg + 0.5 * jnp.mean((value - ret) ** 2)

    def update(carry, k):
        th, opt_state, obs, state = carry

        def collect(c, k):
            obs, state = c
            ka, ks = jax.random.split(k)
            mu = obs @ th["w"] + th["b"]
            a = mu + jnp.exp(th["log_std"]) * jax.random.normal(ka, mu.shape)
            act = jnp.clip(a, low, high)[:, None]
            nobs, state, r, term, trunc, info = jax.vmap(
                env.step, in_axes=(0, 0, 0, None))(
                jax.random.split(ks, n_envs), state, act, params)
            return (nobs, state), (obs, a, logp(th, obs, a), r / 100.0,
                                   info["discount"])

        (obs, state), (o, a, lp, r, disc) = jax.lax.scan(
            collect, (obs, state), jax.random.split(k, n_steps))
        v = o @ th["v"] + th["vb"]
        ret = jax.lax.scan(lambda g, x: ((x[0] + 0.95 * x[1] * g),) * 2,
                           jnp.zeros(n_envs), (r, disc), reverse=True)[1]
        adv = ret - v
        adv = (adv - adv.mean()) / (adv.std() + 1e-8)
        value, grads = jax.value_and_grad(loss)(th, o, a, lp, adv, ret)
        upd, opt_state = opt.update(grads, opt_state, th)
        return (optax.apply_updates(th, upd), opt_state, obs, state), value

    obs, state = jax.vmap(env.reset, in_axes=(0, None))(
        jax.random.split(k_run, n_envs), params)
    carry, losses = jax.lax.scan(update, (theta, opt.init(theta), obs, state),
                                 jax.random.split(k_run, n_updates))
    return losses, theta, carry[0]


def test_ppo_trains_on_the_gymnax_face_without_adapter():
    env, params = E.make("CartPoleBalance-v0")
    losses, first, last = jax.jit(_ppo, static_argnums=0)(env, params,
                                                           jax.random.key(0))
    assert losses.shape == (3,) and np.all(np.isfinite(losses))
    assert not np.allclose(first["w"], last["w"])


def _states():
    """Every public pytree of jaxpole.env, concrete."""
    core = E.CartPole("balance")
    p = core.default_params
    key = jax.random.key(0)
    trees = {"EnvParams": p}
    handover = E.Handover(core, lambda w, o: w @ o, jnp.zeros(5))
    trees["HandoverParams"] = handover.default_params
    for env in (core, E.FilteredObservation(core), E.ObservationHistory(core, 2),
                handover):
        _, s = env.reset(key, env.default_params)
        trees[type(s).__name__] = s
    genv, gp = E.make("CartPoleSwingUp-v0")
    trees["GymnaxParams"] = gp
    trees["GymnaxState"] = genv.reset(key, gp)[1]
    return trees


def test_pickle_deepcopy_and_tree_round_trips():
    trees = _states()
    assert set(trees) >= {"EnvParams", "EnvState", "FilteredState", "HistoryState",
                          "HandoverState", "HandoverParams", "GymnaxParams",
                          "GymnaxState"}
    for name, tree in trees.items():
        for back in (pickle.loads(pickle.dumps(tree)), copy.deepcopy(tree),
                     copy.copy(tree)):
            assert type(back) is type(tree), name
            leaves, treedef = jax.tree_util.tree_flatten(tree)
            b_leaves, b_def = jax.tree_util.tree_flatten(back)
            assert b_def == treedef, name
            for x, y in zip(leaves, b_leaves, strict=True):
                np.testing.assert_array_equal(x, y)
        leaves, treedef = jax.tree_util.tree_flatten(tree)
        again = jax.tree_util.tree_unflatten(treedef, leaves)
        assert jax.tree_util.tree_structure(again) == treedef
    # the environments themselves pickle (a handover's force_fn must, itself)
    key = jax.random.key(3)
    chain = E.ObservationHistory(E.FilteredObservation(E.CartPole()), 3)
    for env in (E.CartPole(), chain, E.make("CartPoleBalance-v0")[0]):
        back = pickle.loads(pickle.dumps(env))
        p = env.default_params
        for x, y in zip(jax.tree_util.tree_leaves(back.reset(key, p)),
                        jax.tree_util.tree_leaves(env.reset(key, p)), strict=True):
            np.testing.assert_array_equal(x, y)
