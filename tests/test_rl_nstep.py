"""n-step returns, delayed policy updates and the new initial-state options
(hand-computed references)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxpole.rl.config import TrainConfig
from jaxpole.rl.ddpg import make_ddpg
from jaxpole.rl.replay import Transition
from jaxpole.rl.train import _Window, make_train, n_step_transition


def _window(rewards, terms, dones):
    n, e = np.shape(rewards)
    obs = np.arange(n * e * 5, dtype=np.float32).reshape(n, e, 5)
    return _Window(
        obs=jnp.asarray(obs),
        action=jnp.asarray(np.arange(n * e, dtype=np.float32).reshape(n, e)),
        reward=jnp.asarray(rewards, jnp.float32),
        next_obs=jnp.asarray(obs + 1000.0),
        terminated=jnp.asarray(terms, jnp.float32),
        done=jnp.asarray(dones, jnp.float32),
    )


def test_n_step_transition_hand_computed():
    g = 0.9
    # env 0: no episode end; env 1: terminated at k=1; env 2: truncated at k=0;
    # env 3: ends at k=2 (last step, terminated)
    r = [[1.0, 2.0, 3.0, 4.0], [10.0, 20.0, 30.0, 40.0], [100.0, 200.0, 300.0, 400.0]]
    term = [[0, 0, 0, 0], [0, 1, 0, 0], [0, 0, 0, 1]]
    done = [[0, 1, 1, 0], [0, 1, 0, 0], [0, 0, 0, 1]]
    w = _window(r, term, done)
    tr = n_step_transition(w, g)
    np.testing.assert_allclose(
        tr.reward,
        [1 + g * 10 + g * g * 100, 2.0, 3.0, 4 + g * 40 + g * g * 400],
        rtol=1e-6,
    )
    np.testing.assert_allclose(tr.steps, [3, 1, 1, 3])
    np.testing.assert_allclose(tr.terminated, [0, 0, 0, 1])
    next_obs = np.asarray(w.next_obs)
    np.testing.assert_allclose(
        tr.next_obs, np.stack([next_obs[2, 0], next_obs[0, 1], next_obs[0, 2],
                               next_obs[2, 3]])
    )
    np.testing.assert_allclose(tr.obs, np.asarray(w.obs)[0])
    # env 1 terminated at k=1 (its second step): steps 2, no bootstrap
    w2 = _window([[1.0], [5.0], [7.0]], [[0], [1], [0]], [[0], [1], [0]])
    t2 = n_step_transition(w2, g)
    np.testing.assert_allclose(t2.reward, [1 + g * 5], rtol=1e-6)
    np.testing.assert_allclose(t2.steps, [2])
    np.testing.assert_allclose(t2.terminated, [1])


def test_n_step_target_uses_gamma_power_steps():
    cfg = TrainConfig(hidden=(8, 8), gamma=0.5, reward_scale=1.0, critic_lr=1e-9,
                      actor_lr=1e-9, tau=1.0, batch_size=2)
    init, update, _ = make_ddpg(cfg)
    agent = init(jax.random.key(0))
    o = jnp.zeros((2, 5))
    from jaxpole.rl.ddpg import make_networks
    actor, critic = make_networks(cfg)
    a_next = actor.apply(agent.target_actor, o)
    q_next = critic.apply(jax.tree_util.tree_map(lambda x: x[0], agent.target_critic),
                          o, a_next)
    q_now = critic.apply(jax.tree_util.tree_map(lambda x: x[0], agent.critic),
                         o, jnp.zeros(2))
    batch = Transition(obs=o, action=jnp.zeros(2), reward=jnp.array([1.0, 1.0]),
                       next_obs=o, terminated=jnp.zeros(2),
                       steps=jnp.array([1.0, 3.0]))
    _, m = update(agent, batch, jax.random.key(1))
    y = 1.0 + jnp.array([0.5, 0.125]) * q_next
    np.testing.assert_allclose(m["critic_loss"], jnp.mean((y - q_now) ** 2),
                               rtol=1e-5)


def test_policy_delay_updates_actor_every_kth_step():
    cfg = TrainConfig(hidden=(8, 8), batch_size=4, policy_delay=2, actor_lr=1e-2)
    init, update, _ = make_ddpg(cfg)
    agent = init(jax.random.key(0))
    k = jax.random.key(2)
    b = Transition(obs=jax.random.normal(k, (4, 5)), action=jnp.zeros(4),
                   reward=jnp.ones(4), next_obs=jnp.ones((4, 5)),
                   terminated=jnp.zeros(4))
    def same(a, b):
        la, lb = jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)
        return all(bool(jnp.all(x == y)) for x, y in zip(la, lb, strict=True))

    a1, _ = update(agent, b, k, jnp.array(False))
    assert same(a1.actor, agent.actor) and same(a1.target_critic, agent.target_critic)
    assert not same(a1.critic, agent.critic)
    a2, _ = update(agent, b, k, jnp.array(True))
    assert not same(a2.actor, agent.actor)
    assert not same(a2.target_critic, agent.target_critic)


def test_n_step_training_runs_and_fills_buffer_with_steps():
    cfg = TrainConfig(num_envs=4, iterations=20, chunk_iterations=10,
                      buffer_size=512, warmup_steps=16, batch_size=8, hidden=(16, 16),
                      n_step=3, policy_delay=2, episode_seconds=0.1)
    tr = make_train(cfg)
    ts, m = jax.jit(tr.train)(jax.random.key(0))
    # the first n - 1 iterations only fill the window
    assert int(ts.buffer.size) == 4 * (20 - 2)
    steps = np.asarray(ts.buffer.data.steps[: int(ts.buffer.size)])
    assert set(np.unique(steps)) <= {1.0, 2.0, 3.0} and (steps < 3).any()
    assert np.isfinite(np.asarray(m["critic_loss"])).all()


@pytest.mark.parametrize("value", [(1.0,), (0.2, 0.1), "a", (0.0, float("nan"))])
def test_init_ranges_validated(value):
    with pytest.raises(ValueError, match="TrainConfig.init_x "):
        TrainConfig(init_x=value)


def test_init_ranges_reach_the_environment():
    cfg = TrainConfig(task="balance", init_x=(-0.1, 0.1), init_x_dot=(0.5, 0.5),
                      init_theta=(0.05, 0.05), init_theta_dot=(-1.0, -1.0))
    p = make_train(cfg).env_params
    np.testing.assert_allclose(p.x0, [-0.1, 0.1])
    np.testing.assert_allclose(p.v0, [0.5, 0.5])
    np.testing.assert_allclose(p.theta0, [0.05, 0.05])
    np.testing.assert_allclose(p.theta_dot0, [-1.0, -1.0])


def test_pair_configs_match_cli_files_and_budgets():
    import json
    import os

    from jaxpole.rl.cli import build_config
    from jaxpole.rl.pair import pair_configs, swingup_candidates

    root = os.path.join(os.path.dirname(__file__), "..", "train", "configs")
    for budget in ("short", "full"):
        cfgs = pair_configs(budget)
        assert cfgs["swingup"].task == "swingup" and cfgs["balance"].task == "balance"
    full, short = pair_configs("full"), pair_configs("short")
    assert short["swingup"].iterations < full["swingup"].iterations
    files = dict(full, swingup_estimate=swingup_candidates("full")["estimate"])
    for task in ("swingup", "balance", "swingup_estimate"):
        path = os.path.join(root, f"pair_{task}.json")

        class A:
            config = path
            task = None
            set = None
            preset = None

        assert build_config(A) == files[task], task
        assert json.load(open(path))["preset"] == "stable"
    with pytest.raises(ValueError, match="budget must be one of"):
        pair_configs("long")


def test_train_pair_rejects_bad_arguments(tmp_path):
    from jaxpole.rl.pair import train_pair

    with pytest.raises(ValueError, match="budget must be one of"):
        train_pair(0, str(tmp_path), budget="huge")
    with pytest.raises(ValueError, match="seed must be an int"):
        train_pair("0", str(tmp_path))


@pytest.mark.slow
def test_train_pair_reproduces_the_shipped_pair(tmp_path):
    """train_pair(seed, budget="full") (~9 min) with the shipped seed gives the
    shipped pair bit for bit (on the development machine), keeps the same swing-up
    candidate by the same validation scores, and gives its score
    (jaxpole/policies/evaluation.json) on the same 1000 Table-3 plants."""
    import json
    import os

    from jaxpole.rl.evaluation import evaluate_pair
    from jaxpole.rl.pair import pair_configs, train_pair
    from jaxpole.rl.policy import SHIPPED

    with open(os.path.join(SHIPPED, "swingup.json")) as f:
        meta = json.load(f)
    seed = meta["seed"]
    info = train_pair(seed, str(tmp_path), budget="full", progress=False)
    assert info["choice"] == meta["candidates"]["kept"]
    assert info["validation_success"] == meta["candidates"]["validation_success"]
    assert set(info["wall_s"]) == {"swingup", "balance"}
    chunks = pair_configs("full")["swingup"].num_chunks
    assert len(info["curves"]["swingup"]["mean_return"]) == chunks
    for task in ("balance", "swingup"):
        got = np.load(info[task] + ".npz")
        want = np.load(os.path.join(SHIPPED, task + ".npz"))
        same = all(np.array_equal(got[k], want[k]) for k in want.files)
        print(f"{task}: bit-identical to the shipped actor: {same}; "
              f"wall {info['wall_s'][task]:.0f} s")
        assert same
    res = evaluate_pair(info["swingup"], info["balance"], settings=("none",))
    with open(os.path.join(SHIPPED, "evaluation.json")) as f:
        shipped = json.load(f)["success"]["none"]
    assert abs(res["none"]["success_rate"] - shipped) < 0.03


def test_energy_shaping_term_hand_values():
    from jaxpole import env
    from jaxpole.params import CartPoleParams

    plant = CartPoleParams()
    p0 = env.make_env_params("swingup")
    p1 = env.make_env_params("swingup", energy_weight=2.0)
    hang = jnp.array([0.0, 0.0, np.pi, 0.0])
    r0, _ = env.reward_and_termination(hang, 1, p0, plant)
    r1, _ = env.reward_and_termination(hang, 1, p1, plant)
    # hanging at rest: E_p / (m g l) = -2, so the term is -0.1 * 2 * 4
    assert float(r1 - r0) == pytest.approx(-0.8, rel=1e-5)
    up = jnp.array([0.0, 0.0, 0.0, 0.0])
    r0, _ = env.reward_and_termination(up, 1, p0, plant)
    r1, _ = env.reward_and_termination(up, 1, p1, plant)
    assert float(r1) == float(r0) == 0.0
    with pytest.raises(ValueError, match="energy_weight must be a finite value"):
        env.make_env_params("swingup", energy_weight=-1.0)


def test_x_and_x_dot_weights_hand_values():
    from jaxpole import env

    s = jnp.array([0.1, 0.5, 0.0, 0.0])
    r0, _ = env.reward_and_termination(s, 1, env.make_env_params("balance"))
    r1, _ = env.reward_and_termination(
        s, 1, env.make_env_params("balance", x_weight=20.0, x_dot_weight=0.5)
    )
    assert float(r0) == pytest.approx(-0.1 * 0.01, rel=1e-5)
    assert float(r1) == pytest.approx(-0.1 * (20 * 0.01 + 0.5 * 0.25), rel=1e-5)
