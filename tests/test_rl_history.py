"""Histories with applied actions (``TrainConfig.action_history``,
`jaxpole.rl.history`): the helpers against hand-built arrays, the trainer's buffer
rows against the recursion that defines them, and the exported controller and the
shared-history composite against frames built by hand."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxpole.env import features
from jaxpole.rl.checkpoint import export_policy
from jaxpole.rl.cli import policy_meta
from jaxpole.rl.config import TrainConfig
from jaxpole.rl.history import history_scale, make_frame, push, view
from jaxpole.rl.networks import DEFAULT_OBS_SCALE, Actor
from jaxpole.rl.policy import (
    controller_from_files,
    make_composite,
    make_policy_controller,
)
from jaxpole.rl.train import make_train

TINY = dict(num_envs=4, iterations=20, chunk_iterations=10, buffer_size=512,
            warmup_steps=16, batch_size=8, hidden=(16, 16))


def test_push_and_view_by_hand():
    f = lambda v: np.full(6, v, np.float32)  # noqa: E731  a frame of one value
    hist = np.concatenate([f(2), f(1), f(0)])
    out = push(jnp.asarray(hist), jnp.asarray(f(3)), jnp.asarray(False), 3)
    np.testing.assert_array_equal(out, np.concatenate([f(3), f(2), f(1)]))
    fresh = push(jnp.asarray(hist), jnp.asarray(f(3)), jnp.asarray(True), 3)
    np.testing.assert_array_equal(fresh, np.tile(f(3), 3))
    # batched, fresh per row
    two = push(jnp.stack([hist, hist]), jnp.stack([f(3), f(4)]),
               jnp.array([False, True]), 3)
    np.testing.assert_array_equal(two[1], np.tile(f(4), 3))
    np.testing.assert_array_equal(two[0], out)
    # a history of 3 frames of 6 (features 0..4 + action 5) seen by narrower readers
    h = np.arange(18, dtype=np.float32)
    np.testing.assert_array_equal(view(jnp.asarray(h), 3, True, 2, False),
                                  [0, 1, 2, 3, 4, 6, 7, 8, 9, 10])
    np.testing.assert_array_equal(view(jnp.asarray(h), 3, True, 1, True), h[:6])
    np.testing.assert_array_equal(view(jnp.asarray(h[:15]), 3, False, 2, False),
                                  h[:10])
    with pytest.raises(ValueError, match="applied actions"):
        view(jnp.asarray(h[:15]), 3, False, 1, True)
    with pytest.raises(ValueError, match="frames"):
        view(jnp.asarray(h), 3, True, 4, True)
    assert history_scale(DEFAULT_OBS_SCALE, 2, True) == (5.0, 1, 1, 1, 0.1, 1) * 2
    np.testing.assert_array_equal(make_frame(jnp.zeros((2, 5)), 0.5, True)[:, 5], 0.5)


@pytest.mark.parametrize("k", [1, 3])
def test_buffer_rows_follow_the_history_recursion(k):
    # 0.1 s episodes (5 steps): resets happen inside the 20 iterations. Row i * N + j
    # is env j at iteration i (one-step transitions, no wrap-around at 80 rows).
    cfg = TrainConfig(**TINY, obs_history=k, action_history=True,
                      episode_seconds=0.1)
    tr = make_train(cfg)
    ts, _ = jax.jit(tr.train)(jax.random.key(3))
    n, w, it = cfg.num_envs, 6, cfg.iterations
    d = jax.tree_util.tree_map(np.asarray, ts.buffer.data)
    obs = d.obs[: it * n].reshape(it, n, -1)
    nxt = d.next_obs[: it * n].reshape(it, n, -1)
    act = d.action[: it * n].reshape(it, n)
    assert obs.shape[-1] == w * k
    # the newest frame of next_obs holds the force applied in that step / 6 N
    np.testing.assert_allclose(nxt[:, :, 5], act, atol=1e-6)
    # the older frames of next_obs are the newest frames of obs
    np.testing.assert_array_equal(nxt[:, :, w:], obs[:, :, : w * (k - 1)])
    # the next row's obs is next_obs (same episode) or a fresh history: the first
    # frame repeated, with action 0
    fresh = np.tile(np.concatenate([obs[1:, :, :5], np.zeros((it - 1, n, 1))], -1),
                    (1, 1, k))
    same = np.all(obs[1:] == nxt[:-1], axis=-1)
    reset = np.all(np.abs(obs[1:] - fresh) < 1e-7, axis=-1)
    assert np.all(same | reset)
    assert reset.sum() >= n * 3  # one reset per env every 5 steps, at least
    assert not np.all(act == 0)


def _net(k, actions, seed=0):
    scale = history_scale(DEFAULT_OBS_SCALE, k, actions)
    net = Actor(hidden=(8, 8), obs_scale=scale)
    return net, net.init(jax.random.key(seed), jnp.zeros(len(scale)))


OBS = [jnp.array([0.01, 0.1, 3.0, 0.2]), jnp.array([0.02, -0.1, 2.9, 0.5]),
       jnp.array([0.03, -0.3, 0.1, 1.5]), jnp.array([0.01, 0.2, 0.05, 0.5])]


def test_controller_frames_hold_its_own_last_command():
    net, p = _net(2, True)
    c = make_policy_controller(p, hidden=(8, 8), history=2, actions=True)
    cs = c.init(jax.random.key(0))
    prev_frame, last = None, 0.0
    for o in OBS[:3]:
        f, cs = c.act(cs, o, jax.random.key(1))
        frame = np.append(np.asarray(features(o)), last)
        older = frame if prev_frame is None else prev_frame
        want = 6.0 * float(net.apply(p, jnp.asarray(np.concatenate([frame, older]))))
        assert float(f) == pytest.approx(want, rel=1e-5)
        prev_frame, last = frame, float(f) / 6.0
    jf, _ = jax.jit(c.act)(cs, OBS[3], jax.random.key(1))  # jit = eager
    ef, _ = c.act(cs, OBS[3], jax.random.key(1))
    assert float(jf) == pytest.approx(float(ef), rel=1e-6)


def test_composite_shares_frames_and_records_whichever_policy_acted():
    # swing-up: 2 frames with actions; balancer: memoryless, features only. Angles
    # 3.0 (swing-up), 0.1 (balancer), 2.9 (swing-up), 0.05 (balancer): the swing-up
    # agent's frames carry the balancer's command too.
    net_s, ps = _net(2, True, 0)
    net_b, pb = _net(1, False, 1)
    swing = make_policy_controller(ps, hidden=(8, 8), history=2, actions=True)
    bal = make_policy_controller(pb, hidden=(8, 8))
    comp = make_composite(swing, bal)
    cs = comp.init(jax.random.key(0))
    frames, last = [], 0.0
    for o in (OBS[0], OBS[2], OBS[1], OBS[3]):
        f, cs = comp.act(cs, o, jax.random.key(1))
        frame = np.append(np.asarray(features(o)), last)
        frames.insert(0, frame)
        hist = np.concatenate([frames[0], frames[1] if len(frames) > 1 else frame])
        if abs(float(o[2])) < 0.17:
            want = 6.0 * float(net_b.apply(pb, features(o)))
        else:
            want = 6.0 * float(net_s.apply(ps, jnp.asarray(hist)))
        assert float(f) == pytest.approx(want, rel=1e-5)
        last = float(f) / 6.0
    assert bool(cs.balancing)


def test_exported_meta_round_trip_and_bad_values(tmp_path):
    cfg = TrainConfig(**TINY, obs_history=2, action_history=True)
    tr = make_train(cfg)
    actor = jax.jit(tr.init)(jax.random.key(0)).agent.actor
    export_policy(str(tmp_path / "swingup"), actor, policy_meta(cfg, 0))
    c = controller_from_files(str(tmp_path / "swingup"))
    assert c.act_fn.actions and c.act_fn.history == 2
    assert c.init(jax.random.key(0))[0].shape == (12,)
    obs = jnp.array([0.0, 0.0, 3.0, 0.0])
    f, _ = c.act(c.init(jax.random.key(0)), obs, jax.random.key(1))
    want = tr.act(actor, jnp.tile(make_frame(features(obs), 0.0, True), 2))
    assert float(f) == pytest.approx(6.0 * float(want), rel=1e-5)
    with pytest.raises(ValueError, match="action_history"):
        TrainConfig(**TINY, action_history="yes")
    # a balancer that reads actions cannot run in a run without them
    with pytest.raises(ValueError, match="applied actions"):
        make_train(TrainConfig(**TINY, obs_history=2,
                               handover=str(tmp_path / "swingup")))
