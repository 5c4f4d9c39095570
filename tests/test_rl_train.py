"""The training run (`jaxpole.rl.train.make_train`): same key same bits, ``train`` =
``init`` + chunks, vmapped seeds = separate runs, one program for any rates, the
non-finite stop, and what the buffer rows hold with the environment's wrappers
(history, the plant for a privileged critic, the hand-over)."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxpole import env as E
from jaxpole.cache import compile_once
from jaxpole.rl.agent import hyper_of
from jaxpole.rl.config import EnvConfig, TrainConfig
from jaxpole.rl.train import check_finite, make_train
from tests._tiny import GROUP, T

pytestmark = GROUP


def _leaves_equal(a, b):
    la, lb = jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)
    return len(la) == len(lb) and all(
        np.array_equal(np.asarray(jax.random.key_data(x) if jnp.issubdtype(
            x.dtype, jax.dtypes.prng_key) else x), np.asarray(
            jax.random.key_data(y) if jnp.issubdtype(y.dtype, jax.dtypes.prng_key)
            else y)) for x, y in zip(la, lb, strict=True))


@pytest.fixture(scope="module")
def tiny():
    """The tiny run's trainer, its jitted init and its compiled chunk (the program
    `jaxpole.rl.driver.TrainingRun` runs for `T`: `compile_once`)."""
    tr = make_train(T)
    init = jax.jit(tr.init)
    return tr, init, compile_once(tr.chunk, init(jax.random.key(0)))


@pytest.mark.default_compile
def test_same_key_same_bits_and_train_equals_init_plus_chunks(tiny):
    tr, init, chunk = tiny
    ts = init(jax.random.key(0))
    for _ in range(2):
        ts, _ = chunk(ts)
    whole, m = jax.jit(tr.train)(jax.random.key(0))
    assert _leaves_equal(ts.agent, whole.agent) and _leaves_equal(ts.buffer,
                                                                  whole.buffer)
    assert m["episodes"].shape == (100,)
    # Table 2's epsilon: 0.995 per DECAY_EVERY = 500 env steps (8 envs per iteration)
    np.testing.assert_allclose(np.asarray(m["epsilon"])[[0, 10, 99]],
                               0.995 ** (np.array([0, 10, 99]) * 8 / 500), rtol=1e-5)
    again = chunk(chunk(init(jax.random.key(0)))[0])[0]
    assert _leaves_equal(ts, again)
    other = chunk(chunk(init(jax.random.key(1)))[0])[0]
    assert not _leaves_equal(ts.agent.actor, other.agent.actor)
    assert int(ts.iteration) == 100 and int(ts.buffer.size) == 800


def test_vmapped_seeds_equal_separate_runs(tiny):
    tr, init, chunk = tiny
    keys = jnp.stack([jax.random.key(0), jax.random.key(3)])
    both = jax.jit(jax.vmap(tr.chunk))(jax.jit(jax.vmap(tr.init))(keys))[0]
    for i, k in enumerate(keys):
        one = chunk(init(k))[0]
        np.testing.assert_allclose(
            jax.tree_util.tree_leaves(one.agent.actor)[0],
            jax.tree_util.tree_leaves(both.agent.actor)[0][i], rtol=1e-5, atol=1e-6)


def test_one_program_serves_any_rates_and_chunk_does_not_retrace(tiny):
    tr, init, chunk = tiny
    a = chunk(init(jax.random.key(0)))[0]
    other = hyper_of(tr.config.replace(gamma=0.5, actor_lr=1e-2, noise_sigma=0.1))
    b0 = jax.jit(tr.init)(jax.random.key(0), other)
    # other rates lower to the same program text: the one compiled program runs them
    assert compile_once(tr.chunk, b0) is chunk
    b = chunk(b0)[0]
    chunk(a)
    assert not _leaves_equal(a.agent.critic, b.agent.critic)


def test_the_actor_cools_down_over_the_last_iterations_only(tiny):
    tr, init, chunk = tiny
    cool = hyper_of(tr.config.replace(actor_cooldown=0.5))  # the second chunk
    plain, cooled = init(jax.random.key(0)), jax.jit(tr.init)(jax.random.key(0), cool)
    assert compile_once(tr.chunk, cooled) is chunk  # the cool-down is data
    plain, cooled = chunk(plain)[0], chunk(cooled)[0]
    assert _leaves_equal(plain.agent, cooled.agent)  # before the cool-down: same bits
    plain, cooled = chunk(plain)[0], chunk(cooled)[0]
    rate = lambda opt: float(opt[1].hyperparams["learning_rate"])  # noqa: E731
    # the last update ran at iteration 99: 1/50 of the rate; the critic's unchanged
    assert rate(cooled.agent.actor_opt) == pytest.approx(tr.config.actor_lr / 50)
    assert rate(plain.agent.actor_opt) == pytest.approx(tr.config.actor_lr)
    assert rate(cooled.agent.critic_opt) == pytest.approx(tr.config.critic_lr)
    assert not _leaves_equal(plain.agent.actor, cooled.agent.actor)


def test_a_non_finite_loss_stops_updates_and_is_named(tiny):
    tr, init, chunk = tiny
    bad = hyper_of(tr.config).replace(critic_lr=jnp.float32(jnp.nan))
    ts0 = jax.jit(tr.init)(jax.random.key(0), bad)
    ts, _ = chunk(ts0)
    assert int(ts.nonfinite_iteration) == 7  # the first learning one (64 / 8 - 1)
    assert _leaves_equal(ts.agent.actor, ts0.agent.actor)
    with pytest.raises(FloatingPointError, match="iteration 7"):
        check_finite(ts)


def test_history_rows_shift_and_the_privileged_critic_sees_each_envs_plant():
    cfg = T.replace(privileged_critic=True,
                    env=EnvConfig(obs_history=3, noise_variance=0.0))
    tr = make_train(cfg)
    ts0 = jax.jit(tr.init)(jax.random.key(0))
    assert ts0.obs.shape == (8, 15)
    np.testing.assert_array_equal(ts0.obs[:, :5], ts0.obs[:, 5:10])  # fresh: filled
    ts, _ = jax.jit(tr.chunk)(ts0)
    d = ts.buffer.data
    rows = slice(0, 8)  # the first iteration's rows, no episode ended
    np.testing.assert_array_equal(d.next_obs[rows, 5:], d.obs[rows, :10])
    plants = ts0.env_state.env_state.plant  # ObservationHistory(CartPole)
    want = E.plant_features(plants, tr.env_params.ranges)
    np.testing.assert_allclose(d.privileged[rows], want, atol=1e-6)
    assert len(set(np.round(np.asarray(want[:, 0]), 5))) == 8  # plants differ


def test_sensor_noise_std_is_noise_on_the_measured_state_under_the_papers():
    from jaxpole.rl.envs import make_env

    std = (0.0, 0.01, 0.0, 0.05)  # the velocities of LAB_NOISE_STD
    env, p = make_env("balance", EnvConfig(noise_variance=0.0, sensor_noise_std=std))
    assert isinstance(env, E.ObservationNoise) and env.space == "state"
    keys = jax.random.split(jax.random.key(0), 4000)
    obs, st = jax.jit(jax.vmap(env.reset, in_axes=(0, None)))(keys, p)
    err = np.asarray(obs) - np.asarray(E.features(jax.vmap(env.true_state)(st)))
    # noise where the sensors make it: on x_dot and theta_dot, none on x and theta
    np.testing.assert_allclose(err[:, [1, 4]].std(axis=0), [0.01, 0.05], rtol=0.05)
    np.testing.assert_array_equal(err[:, [0, 2, 3]], 0.0)
    # with the paper's feature noise too: the paper's outside, on the features
    both, _ = make_env("balance", EnvConfig(noise_variance=0.01, sensor_noise_std=std))
    assert both.space == "observation" and both._env.space == "state"
    plain, _ = make_env("balance", EnvConfig(noise_variance=0.0))
    assert isinstance(plain, E.CartPole)


def test_hanging_starts_wrap_the_core_under_the_noise():
    from jaxpole.rl.envs import make_env

    env, _ = make_env("swingup", EnvConfig(noise_variance=0.0, hanging_starts=0.25,
                                           sensor_noise_std=(0.0, 0.01, 0.0, 0.05)))
    assert isinstance(env, E.ObservationNoise)
    assert isinstance(env._env, E.HangingStarts) and env._env.fraction == 0.25
    plain, _ = make_env("swingup", EnvConfig(noise_variance=0.0))
    assert isinstance(plain, E.CartPole)


def test_filtered_episodes_put_the_filter_over_the_starts_under_the_history():
    from jaxpole.rl.envs import make_env

    env, p = make_env("swingup", EnvConfig(noise_variance=0.0, hanging_starts=0.2,
                                           filtered_episodes=1.0, obs_history=2))
    assert isinstance(env, E.ObservationHistory)
    filt = env._env
    assert isinstance(filt, E.FilteredObservation) and filt.fraction == 1.0
    assert isinstance(filt._env, E.HangingStarts)
    # every episode observes the estimate: the paper's noise, filtered
    keys = jax.random.split(jax.random.key(0), 2000)
    obs, st = jax.jit(jax.vmap(env.reset, in_axes=(0, None)))(keys, p)
    truth = jax.jit(jax.vmap(env.true_state))(st)
    err = np.asarray(st.env_state.estimate - truth)
    np.testing.assert_allclose(err.std(axis=0), 0.1, rtol=0.1)  # x^ = y at reset
    np.testing.assert_allclose(obs[:, :5], jax.vmap(E.features)(
        st.env_state.estimate), atol=1e-6)
    assert isinstance(make_env("swingup", EnvConfig(noise_variance=0.0))[0], E.CartPole)


def test_the_handover_balancer_drives_the_env_near_the_top(tmp_path):
    from jaxpole.rl.checkpoint import export_policy
    from jaxpole.rl.envs import load_balancer, make_env
    from jaxpole.rl.networks import DEFAULT_OBS_SCALE, Actor

    p = Actor(hidden=(8, 8)).init(jax.random.key(0), jnp.zeros(5))
    prefix = str(tmp_path / "balance")
    export_policy(prefix, p, dict(task="balance", hidden=[8, 8], force_limit=6.0))
    env, params = make_env("swingup", EnvConfig(obs_history=2, noise_variance=0.0),
                           load_balancer(prefix))
    assert isinstance(env, E.Handover)
    obs, st = env.reset(jax.random.key(0), params)
    near = st.replace(obs=jnp.asarray([0.0, 0.0, 0.0, 1.0, 0.0] * 2))  # upright
    _, _, _, _, _, info = env.step(jax.random.key(1), near, jnp.float32(3.0), params)
    want = 6.0 * float(Actor(hidden=(8, 8)).apply(p, near.obs[:5]))
    assert bool(info["handed_over"]) and float(info["force"]) == pytest.approx(
        want, rel=1e-5)
    assert isinstance(params, E.HandoverParams) and _leaves_equal(params.weights, p)
    # the balancer is data: other weights in the params, another force
    other = Actor(hidden=(8, 8)).init(jax.random.key(1), jnp.zeros(5))
    info2 = env.step(jax.random.key(1), near, jnp.float32(3.0),
                     params.replace(weights=other))[5]
    assert float(info2["force"]) == pytest.approx(
        6.0 * float(Actor(hidden=(8, 8)).apply(other, near.obs[:5])), rel=1e-5)
    import pickle  # the env pickles (its apply_fn is an ActorForce, no closure)

    back = pickle.loads(pickle.dumps(env))
    assert back.apply_fn == env.apply_fn
    assert float(back.step(jax.random.key(1), near, jnp.float32(3.0), params)[5][
        "force"]) == float(info["force"])
    three = Actor(hidden=(8, 8), obs_scale=DEFAULT_OBS_SCALE * 3)
    export_policy(prefix, three.init(jax.random.key(0), jnp.zeros(15)),
                  dict(task="balance", hidden=[8, 8], obs_history=3))
    with pytest.raises(ValueError, match="reads 3 observations"):
        make_env("swingup", EnvConfig(obs_history=2), load_balancer(prefix))


@pytest.fixture(scope="module")
def two_balancers(tmp_path_factory):
    """Swing-up configs behind two exported balancers of one architecture (seeds 0
    and 1), started near the top so that the balancer acts from the first step."""
    from jaxpole.rl.checkpoint import export_policy
    from jaxpole.rl.envs import load_balancer
    from jaxpole.rl.networks import Actor

    folder = tmp_path_factory.mktemp("balancers")
    config = T.replace(env=EnvConfig(
        noise_variance=0.0, start=dict(theta=[-0.15, 0.15], theta_dot=[0.0, 0.0])))
    trainers = []
    for seed in (0, 1):
        w = Actor(hidden=(8, 8)).init(jax.random.key(seed), jnp.zeros(5))
        prefix = str(folder / f"balance{seed}")
        export_policy(prefix, w, dict(task="balance", hidden=[8, 8], force_limit=6.0))
        trainers.append(make_train(config, balancer=load_balancer(prefix)))
    tr = trainers[0]
    return tr, trainers[1], jax.jit(tr.init)


class _Frozen(E.Wrapper):
    """Today's closure form: the env ignores the params it is given and uses
    ``params``, constants of the compiled program."""

    def __init__(self, env, params):
        super().__init__(env)
        self.frozen = params

    def reset_env(self, key, params):
        return self._env.reset_env(key, self.frozen)

    def step_env(self, key, state, action, params):
        return self._env.step_env(key, state, action, self.frozen)


@pytest.mark.slow  # ~30 s cold, the one-program check is also in test_rl_pair
@pytest.mark.default_compile
def test_two_balancers_share_one_compiled_chunk_and_match_the_closure_form(
        two_balancers):
    tr_a, tr_b, init = two_balancers
    assert isinstance(tr_a.env, E.Handover)
    assert isinstance(tr_a.env_params, E.HandoverParams)
    w_a, w_b = tr_a.env_params.weights, tr_b.env_params.weights
    assert not _leaves_equal(w_a, w_b)
    traces = []

    def counted(ts):
        traces.append(1)  # a Python side effect: once per trace
        return tr_a.chunk(ts)

    chunk = jax.jit(counted)
    key = jax.random.key(0)
    ts_a = init(key)
    ts_b = init(key, None, tr_b.env_params)  # B's weights, read by make_env
    out_a, m_a = chunk(ts_a)
    out_b, m_b = chunk(ts_b)
    assert len(traces) == 1 and chunk._cache_size() == 1
    assert not _leaves_equal(out_a.buffer.data.next_obs, out_b.buffer.data.next_obs)
    assert not _leaves_equal(out_a.agent.actor, out_b.agent.actor)
    # two runs (two make_train calls) lower to the same program: one entry of the
    # persistent compilation cache serves both
    text_a = jax.jit(tr_a.chunk).lower(ts_a).as_text()
    assert text_a == jax.jit(tr_b.chunk).lower(ts_b).as_text()
    # B's run equals B's own trainer
    own_b = jax.jit(tr_b.chunk)(jax.jit(tr_b.init)(key))[0]
    assert _leaves_equal(own_b, out_b)
    # regression: balancer A closed over (a constant of the program) and every env
    # param a constant too, as before, gives the same bits
    apply_fn = tr_a.env.apply_fn
    closure = E.Handover(tr_a.env._env, lambda obs: apply_fn(w_a, obs),
                         threshold=tr_a.env.threshold)
    const = tr_a.env_params.replace(weights=None)
    tr_c = make_train(tr_a.config, env=_Frozen(closure, const), env_params=const)
    out_c, m_c = jax.jit(tr_c.chunk)(jax.jit(tr_c.init)(key))
    assert _leaves_equal(out_c.replace(env_params=None),
                         out_a.replace(env_params=None))
    assert _leaves_equal(m_c, m_a)


def test_vmap_over_keys_and_balancers_equals_separate_runs(two_balancers):
    # train vmapped over two (key, balancer) pairs, through the scale-out's
    # train_seeds (one process), against each run alone: init + num_chunks (2)
    # chunks of the sweep's program in test_rl_pair (compile_once: compiled once)
    import jaxpole.distributed as dist

    tr_a, tr_b, init = two_balancers
    keys = jnp.stack([jax.random.key(0), jax.random.key(3)])
    both = jax.tree_util.tree_map(lambda a, b: jnp.stack([a, b]),
                                  tr_a.env_params.weights, tr_b.env_params.weights)
    whole = dist.train_seeds(
        lambda k, w: tr_a.train(k, None, tr_a.env_params.replace(weights=w)),
        keys, both)[0]
    chunk = compile_once(tr_a.chunk, init(keys[0], None, tr_a.env_params))
    for i, (k, tr) in enumerate(((keys[0], tr_a), (keys[1], tr_b))):
        one = chunk(init(k, None, tr.env_params))[0]
        alone = chunk(one)[0]
        at = functools.partial(jax.tree_util.tree_map, lambda x, i=i: x[i])
        assert _leaves_equal(at(whole.env_params.weights), tr.env_params.weights)
        # the first chunk's transitions (the buffer does not wrap), then all
        first = int(one.buffer.size)
        next_obs = at(whole.buffer.data.next_obs)
        np.testing.assert_allclose(next_obs[:first],
                                   one.buffer.data.next_obs[:first], rtol=1e-5,
                                   atol=1e-6)
        np.testing.assert_allclose(next_obs, alone.buffer.data.next_obs, rtol=1e-4,
                                   atol=1e-5)
        np.testing.assert_allclose(
            jax.tree_util.tree_leaves(alone.agent.actor)[0],
            jax.tree_util.tree_leaves(whole.agent.actor)[0][i], rtol=1e-4,
            atol=1e-5)


@pytest.mark.slow
def test_end_to_end_balance_training_learns():
    """A short noise-free balance run must beat the untrained actor clearly."""
    from jaxpole.evaluate import evaluate
    from jaxpole.params import sample_params
    from jaxpole.rl.policy import make_policy_controller

    cfg = TrainConfig(task="balance", num_envs=128, iterations=2000,
                      chunk_iterations=500, updates_per_step=4, warmup_steps=5000,
                      buffer_size=200_000, batch_size=256, gamma=0.99, tau=5e-3,
                      actor_lr=3e-4, twin_critic=True, layer_norm=True,
                      noise="gaussian", per_env_noise=True,
                      env=EnvConfig(noise_variance=0.0))
    tr = make_train(cfg)
    ts0 = jax.jit(tr.init)(jax.random.key(0))
    ts, _ = jax.jit(tr.train)(jax.random.key(0))
    check_finite(ts)
    plants = sample_params(jax.random.key(1), n=64)
    u = jax.random.uniform(jax.random.key(2), (64, 4), minval=-1, maxval=1)
    s0 = u * jnp.array([0.03, 0.2, 0.1, 0.5])
    rates = []
    for agent in (ts0.agent, ts.agent):
        c = make_policy_controller(agent.actor, layer_norm=True)
        m = evaluate(c, plants, jax.random.key(3), states0=s0, duration=10.0)
        rates.append(float(np.mean(m.success)))
    assert rates[0] < 0.05 and rates[1] > 0.3, rates
