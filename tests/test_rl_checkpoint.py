"""Checkpoints (`jaxpole.rl.checkpoint`): round trip of a whole training state, only
orbax's step directories count, the newest intact one is found, damaged ones are
reported; policy export is atomic and reads back."""

import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxpole.cache import compile_once
from jaxpole.rl import checkpoint as ck
from jaxpole.rl.train import make_train
from tests._tiny import GROUP
from tests._tiny import T as TINY

pytestmark = GROUP


@pytest.fixture(scope="module")
def state():
    """The tiny run's state after its first chunk (its chunk program is the
    driver's: `compile_once`)."""
    tr = make_train(TINY)
    ts = jax.jit(tr.init)(jax.random.key(0))
    return compile_once(tr.chunk, ts)(ts)[0]


def _equal(a, b):
    a, b = ck._to_saveable(a), ck._to_saveable(b)
    return all(np.array_equal(x, y) for x, y in zip(
        jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b), strict=True))


def test_round_trip_and_only_orbax_steps_count(state, tmp_path):
    d = str(tmp_path / "ck")
    record = {"config": TINY.to_dict(), "seeds": [0]}
    assert ck.save_checkpoint(d, state, record) == 50
    os.makedirs(os.path.join(d, "999"))  # a stray directory
    os.makedirs(os.path.join(d, "notes"))
    assert ck.steps(d) == [50]
    back, rec, step = ck.restore_latest(d, state)
    assert step == 50 and rec == record and _equal(back, state)
    assert ck.steps(str(tmp_path / "none")) == []
    with pytest.raises(FileNotFoundError, match="nothing to resume"):
        ck.restore_latest(str(tmp_path / "none"), state)


def test_a_damaged_or_foreign_checkpoint_is_reported(state, tmp_path):
    d = str(tmp_path / "ck")
    ck.save_checkpoint(d, state, {})
    other = make_train(TINY.replace(hidden=(4, 4)))
    like = jax.eval_shape(other.init, jax.random.key(0))
    with pytest.raises(ValueError, match="no intact checkpoint.*--overwrite"):
        ck.restore_latest(d, like)
    assert ck.discard_after(d, 5) == [50] and ck.steps(d) == []


def test_export_and_load_actor(tmp_path):
    params = {"params": {"Dense_0": {"kernel": jnp.ones((5, 3))}}}
    ck.export_policy(str(tmp_path / "p" / "a"), params, {"task": "balance"})
    back, meta = ck.load_actor(str(tmp_path / "p" / "a"))
    np.testing.assert_array_equal(back["params"]["Dense_0"]["kernel"], 1.0)
    assert meta == {"task": "balance"}
    assert sorted(os.listdir(tmp_path / "p")) == ["a.json", "a.npz"]  # no temp files


def test_saves_below_a_stray_step_directory_are_kept_and_retention_is_ours(
        state, tmp_path):
    # orbax alone would take a stray "999" for its newest step and skip every save
    # below it; here every save lands, the newest MAX_TO_KEEP stay, 999 is untouched
    d = str(tmp_path / "ck")
    os.makedirs(os.path.join(d, "999"))
    with ck.Checkpointer(d) as saver:
        for i in range(ck.MAX_TO_KEEP + 2):
            saver.save(state.replace(iteration=state.iteration + i), {"i": i})
    assert ck.steps(d) == [50 + i for i in range(2, ck.MAX_TO_KEEP + 2)]
    assert os.path.isdir(os.path.join(d, "999"))
    _, rec, step = ck.restore_latest(d, state)
    assert step == 50 + ck.MAX_TO_KEEP + 1 and rec == {"i": ck.MAX_TO_KEEP + 1}
