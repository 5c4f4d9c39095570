"""Hand-over states (`jaxpole.rl.arrivals`) and training from a bank of start states."""

import jax
import numpy as np
import pytest

from jaxpole.dynamics import wrap_angle
from jaxpole.evaluate import hanging_states
from jaxpole.params import sample_params
from jaxpole.rl.arrivals import arrival_states, main
from jaxpole.rl.config import TrainConfig
from jaxpole.rl.policy import SHIPPED, load_policy
from jaxpole.rl.train import make_env_params, make_train
from jaxpole.simulate import simulate_batch


def test_arrivals_are_the_region_entries_of_each_rollout():
    comp = load_policy()
    key = jax.random.key(5)
    got = arrival_states(comp, key, n=3, duration=8.0)
    # the same rollouts, entries found by a Python loop over each trajectory (a
    # separate unbatched rollout drifts apart in float32 over 8 s of swinging)
    kp, ke = jax.random.split(key)
    plants = sample_params(kp, n=3)
    r = simulate_batch(plants, comp, hanging_states(3), jax.random.split(ke, 3),
                       n_steps=400, dt=0.02)
    want = []
    for s in np.asarray(r.states, np.float64):
        th = np.abs(np.asarray(wrap_angle(s[:, 2])))
        for k in range(1, len(s)):
            if th[k] < 0.17 <= th[k - 1]:
                want.append(np.r_[s[k, :2], wrap_angle(s[k, 2]), s[k, 3]])
    assert len(want) >= 3  # the shipped pair swings every plant up
    assert np.all(np.abs(got[:, 2]) < 0.17)
    np.testing.assert_allclose(got, np.array(want, np.float32), rtol=1e-6,
                               atol=1e-6)
    with pytest.raises(ValueError, match="n must be"):
        arrival_states(comp, key, n=0)


def test_cli_writes_a_bank_that_trains(tmp_path, capsys):
    out = str(tmp_path / "arr.npy")
    assert main([f"{SHIPPED}/swingup", f"{SHIPPED}/balance", out, "--n", "4"]) == 0
    bank = np.load(out)
    assert bank.ndim == 2 and bank.shape[1] == 4 and len(bank) >= 4
    assert "entries from 4 plants" in capsys.readouterr().out
    cfg = TrainConfig(task="balance", num_envs=4, iterations=20, chunk_iterations=10,
                      buffer_size=256, warmup_steps=16, batch_size=8, hidden=(8, 8),
                      start_states=out, start_states_fraction=1.0)
    p = make_env_params(cfg)
    np.testing.assert_array_equal(np.asarray(p.start_states), bank)
    trainer = make_train(cfg)
    ts, _ = jax.jit(trainer.train)(jax.random.key(0))
    assert int(ts.iteration) == 20
    # every environment started from a bank row
    s0 = np.asarray(jax.jit(trainer.init)(jax.random.key(0)).env_state.state)
    assert np.all(np.any(np.all(s0[:, None] == bank[None], -1), 1))


def test_bad_start_states_are_rejected_before_compilation(tmp_path):
    with pytest.raises(ValueError, match="start_states"):
        TrainConfig(start_states=str(tmp_path / "missing.npy"))
    with pytest.raises(ValueError, match="start_states_fraction"):
        TrainConfig(start_states_fraction=1.5)
    junk = tmp_path / "junk.npy"
    junk.write_text("not an array")
    with pytest.raises(ValueError, match="not a readable .npy"):
        make_env_params(TrainConfig(start_states=str(junk)))
    wrong = tmp_path / "wrong.npy"
    np.save(wrong, np.zeros((3, 5)))
    with pytest.raises(ValueError, match=r"shape \(K, 4\)"):
        make_env_params(TrainConfig(start_states=str(wrong)))
