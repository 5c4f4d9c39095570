"""n-step returns (`jaxpole.rl.nstep`) against hand-computed windows, and the
window's recursion (push = shift in the newest step)."""

import jax.numpy as jnp
import numpy as np

from jaxpole.rl.nstep import make_nstep, n_step_transition
from jaxpole.rl.replay import Transition


def _window(rewards, terms):
    n, e = np.shape(rewards)
    obs = np.arange(n * e * 5, dtype=np.float32).reshape(n, e, 5)
    return Transition(
        obs=jnp.asarray(obs),
        action=jnp.asarray(np.arange(n * e, dtype=np.float32).reshape(n, e)),
        reward=jnp.asarray(rewards, jnp.float32),
        next_obs=jnp.asarray(obs + 1000.0),
        terminated=jnp.asarray(terms, jnp.float32),
    )


def test_n_step_transition_hand_computed():
    g = 0.9
    # env 0: no episode end; env 1: terminated at k=1; env 2: truncated at k=0;
    # env 3: ends at k=2 (last step, terminated)
    r = [[1.0, 2.0, 3.0, 4.0], [10.0, 20.0, 30.0, 40.0], [100.0, 200.0, 300.0, 400.0]]
    term = [[0, 0, 0, 0], [0, 1, 0, 0], [0, 0, 0, 1]]
    done = jnp.asarray([[0, 1, 1, 0], [0, 1, 0, 0], [0, 0, 0, 1]], bool)
    w = _window(r, term)
    tr = n_step_transition(w, done, g)
    np.testing.assert_allclose(
        tr.reward, [1 + g * 10 + g * g * 100, 2.0, 3.0, 4 + g * 40 + g * g * 400],
        rtol=1e-6)
    np.testing.assert_allclose(tr.steps, [3, 1, 1, 3])
    np.testing.assert_allclose(tr.terminated, [0, 0, 0, 1])
    nxt = np.asarray(w.next_obs)
    np.testing.assert_allclose(
        tr.next_obs, np.stack([nxt[2, 0], nxt[0, 1], nxt[0, 2], nxt[2, 3]]))
    np.testing.assert_allclose(tr.obs, np.asarray(w.obs)[0])
    # terminated at its second step: 2 steps, no bootstrap
    w2 = _window([[1.0], [5.0], [7.0]], [[0], [1], [0]])
    t2 = n_step_transition(w2, jnp.asarray([[0], [1], [0]], bool), g)
    np.testing.assert_allclose(t2.reward, [1 + g * 5], rtol=1e-6)
    np.testing.assert_allclose(t2.steps, [2])
    np.testing.assert_allclose(t2.terminated, [1])


def test_push_shifts_the_newest_step_in_and_one_step_is_the_identity():
    init, push = make_nstep(3)
    steps = [_window([[float(k)]], [[0]]) for k in range(4)]
    one = lambda t: Transition(*(x[0] if x is not None else None for x in t))  # noqa
    window = init(one(steps[0]))
    for s in steps:
        window, out = push(window, one(s), jnp.zeros((1,), bool), 0.5)
    # after 4 pushes the window holds steps 1, 2, 3: return 1 + 0.5 2 + 0.25 3
    np.testing.assert_allclose(out.reward, [1 + 1.0 + 0.75])
    np.testing.assert_allclose(out.steps, [3])
    init1, push1 = make_nstep(1)
    assert init1(one(steps[0])) is None
    w, out1 = push1(None, one(steps[2]), jnp.zeros((1,), bool), 0.5)
    assert w is None and out1 is not None and float(out1.reward[0]) == 2.0
