"""Validation on the second device while training goes on (`jaxpole.rl.overlap`):
the same training state, the same kept actor, the same metrics as `chunk`."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxpole.rl.config import TrainConfig
from jaxpole.rl.overlap import OverlappedChunks
from jaxpole.rl.train import make_train
from tests.test_rl_checkpoint import _leaves_equal  # asserts, PRNG keys too

TINY = dict(num_envs=4, iterations=40, chunk_iterations=10, buffer_size=512,
            warmup_steps=16, batch_size=8, hidden=(16, 16))

pytestmark = pytest.mark.skipif(
    len(jax.devices()) < 2, reason="needs two devices (tests/conftest.py sets them)"
)


def _both_ways(cfg, validate=None):
    """Every chunk through ``trainer.chunk`` and through `OverlappedChunks`, the
    latter dispatched one chunk ahead as `run_training` does."""
    tr = make_train(cfg, validate=validate)
    init, chunk = jax.jit(tr.init), jax.jit(tr.chunk)
    ts, ref = init(jax.random.key(2)), []
    for _ in range(cfg.num_chunks):
        ts, m = chunk(ts)
        ref.append((ts, m))
    runner = OverlappedChunks(tr, jax.devices()[1])
    ts = init(jax.random.key(2))
    best, got = ts.best, []
    pending = runner.dispatch(ts, 0)
    for c in range(cfg.num_chunks):
        handle = pending
        if c + 1 < cfg.num_chunks:  # the next chunk starts from the stale best
            pending = runner.dispatch(handle.state, (c + 1) * cfg.chunk_iterations)
        ts, m = runner.collect(handle, best)
        best = ts.best
        got.append((ts, m))
    return ref, got


def _assert_same_runs(ref, got):
    for (ts_a, m_a), (ts_b, m_b) in zip(ref, got, strict=True):
        _leaves_equal(ts_a, ts_b)
        assert set(m_a) == set(m_b)
        for k in m_a:
            np.testing.assert_array_equal(np.asarray(m_a[k]), np.asarray(m_b[k]))


def test_real_validation_on_the_second_device_keeps_the_same_actor():
    cfg = TrainConfig(**TINY, validation_plants=4, validation_every=5,
                      validation_from=20)
    ref, got = _both_ways(cfg)
    _assert_same_runs(ref, got)
    m = got[-1][1]["validation_success"]
    assert np.isfinite(np.asarray(m)).all()
    assert np.isnan(np.asarray(got[0][1]["validation_success"])).all()  # not due


def test_ties_go_to_the_later_actor_and_the_averaged_actor_competes():
    # a synthetic score with many ties, so the tie rule decides the kept actor
    def score(actor):
        total = sum(jnp.sum(x) for x in jax.tree_util.tree_leaves(actor))
        return jnp.round(jnp.sin(1e4 * total)) / 2.0

    cfg = TrainConfig(**TINY, validation_plants=4, validation_every=5,
                      actor_average=0.1)
    ref, got = _both_ways(cfg, validate=score)
    _assert_same_runs(ref, got)
    scores = np.concatenate([np.asarray(m["validation_success"][4::5])
                             for _, m in got])
    assert len(set(scores.tolist())) < len(scores)  # ties happened


def test_a_configuration_without_validation_is_refused():
    with pytest.raises(ValueError, match="does not validate"):
        OverlappedChunks(make_train(TrainConfig(**TINY)), jax.devices()[1])


def test_run_training_interrupted_and_resumed_equals_the_pure_train(tmp_path):
    # run_training validates on the second device (one seed, two devices); stopped
    # after 20 iterations and resumed to 40 it must give what train(key) gives
    from jaxpole.rl.cli import run_training

    cfg = TrainConfig(**TINY, validation_plants=4, validation_every=5,
                      validation_from=15)
    want, m = jax.jit(make_train(cfg).train)(jax.random.key(0))
    run_training(cfg.replace(iterations=20), [0], str(tmp_path), progress=False)
    got, rows = run_training(cfg, [0], str(tmp_path), resume=True, progress=False)
    _leaves_equal(got, want)
    assert [float(r["validation_success"]) for r in rows[1:]] == [
        float(m["validation_success"][i]) for i in (19, 29, 39)
    ]


def test_run_training_on_a_given_device_keeps_the_run_and_its_validation_there(
        tmp_path, monkeypatch):
    # `device=` (train_pair's candidates): the state lives on that device and every
    # validation runs there as the stand-alone program of OverlappedChunks, the
    # program a run on the default device validates with on the second one (a
    # score fused into the chunk can differ under noise: jaxpole/rl/overlap.py)
    from jaxpole.rl import overlap
    from jaxpole.rl.cli import run_training

    used = []

    class Recording(OverlappedChunks):
        def __init__(self, trainer, device):
            used.append(device)
            super().__init__(trainer, device)

    monkeypatch.setattr(overlap, "OverlappedChunks", Recording)
    cfg = TrainConfig(**TINY, validation_plants=4, validation_every=5,
                      validation_from=15)
    dev = jax.devices()[1]
    got, rows = run_training(cfg, [0], str(tmp_path / "on1"), progress=False,
                             device=dev)
    assert used == [dev]
    for leaf in jax.tree_util.tree_leaves(got.agent):
        assert leaf.devices() == {dev}
    ref, ref_rows = run_training(cfg, [0], str(tmp_path / "default"), progress=False)
    assert used == [dev, jax.devices()[1]]
    _leaves_equal(got, ref)
    np.testing.assert_array_equal(  # NaN before validation_from
        [float(r["validation_success"]) for r in rows],
        [float(r["validation_success"]) for r in ref_rows],
    )
