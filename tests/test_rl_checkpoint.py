"""Checkpoints: round trip, resume == uninterrupted, clear errors, atomicity."""

import os
import shutil

import jax
import numpy as np
import pytest

from jaxpole.rl.checkpoint import (
    Checkpointer,
    latest_step,
    restore_checkpoint,
    save_checkpoint,
)
from jaxpole.rl.config import TrainConfig
from jaxpole.rl.train import make_train

CFG = TrainConfig(num_envs=4, iterations=30, chunk_iterations=10, buffer_size=256,
                  warmup_steps=16, batch_size=8, hidden=(16, 16))


def _leaves_equal(a, b):
    la, lb = jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)
    assert len(la) == len(lb)
    for x, y in zip(la, lb, strict=True):
        if jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key):
            x, y = jax.random.key_data(x), jax.random.key_data(y)
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


@pytest.fixture(scope="module")
def trainer():
    tr = make_train(CFG)
    return tr, jax.jit(tr.init), jax.jit(tr.chunk)


def _advance(chunk, ts, chunks=2):
    for _ in range(chunks):
        ts, _ = chunk(ts)
    return ts


def test_round_trip_and_resume_equals_uninterrupted(trainer, tmp_path):
    tr, init, chunk = trainer
    ts = init(jax.random.key(0))
    ts, _ = chunk(ts)
    save_checkpoint(str(tmp_path), ts, CFG)
    restored = restore_checkpoint(str(tmp_path), ts, CFG)
    _leaves_equal(ts, restored)
    uninterrupted = _advance(chunk, ts)
    resumed = restore_checkpoint(str(tmp_path), init(jax.random.key(9)), CFG)
    _leaves_equal(uninterrupted, _advance(chunk, resumed))


def test_background_checkpoints_are_complete_and_resume_exactly(trainer, tmp_path):
    tr, init, chunk = trainer
    ts = init(jax.random.key(4))
    saved = []
    with Checkpointer(str(tmp_path)) as ckpt:
        for _ in range(3):
            ts, _ = chunk(ts)  # runs while the previous state is being written
            saved.append(ts)
            assert ckpt.save(ts, CFG) == int(ts.iteration)
    assert latest_step(str(tmp_path)) == int(saved[-1].iteration)
    assert sorted(int(d) for d in os.listdir(tmp_path)) == [
        int(t.iteration) for t in saved[1:]  # max_to_keep = 2
    ]
    _leaves_equal(restore_checkpoint(str(tmp_path), ts, CFG), saved[-1])
    _leaves_equal(
        restore_checkpoint(str(tmp_path), ts, CFG, step=int(saved[1].iteration)),
        saved[1],
    )


def test_a_run_extended_on_resume_equals_the_longer_run(trainer, tmp_path):
    tr, init, chunk = trainer
    short, longer = CFG.replace(iterations=20), CFG.replace(iterations=40)
    ts = _advance(chunk, init(jax.random.key(3)))
    save_checkpoint(str(tmp_path), ts, short)
    straight = _advance(chunk, ts)
    resumed = restore_checkpoint(str(tmp_path), init(jax.random.key(9)), longer)
    _leaves_equal(straight, _advance(chunk, resumed))
    with pytest.raises(ValueError, match=r"\['gamma'\].*only \['iterations'\]"):
        restore_checkpoint(str(tmp_path), ts, longer.replace(gamma=0.9))


def test_missing_and_corrupt_checkpoints_give_clear_errors(trainer, tmp_path):
    tr, init, chunk = trainer
    ts = init(jax.random.key(0))
    with pytest.raises(FileNotFoundError, match="no checkpoint directory"):
        restore_checkpoint(str(tmp_path / "none"), ts)
    os.makedirs(tmp_path / "empty")
    with pytest.raises(FileNotFoundError, match="no complete checkpoint"):
        restore_checkpoint(str(tmp_path / "empty"), ts)
    d = tmp_path / "c"
    step = save_checkpoint(str(d), ts, CFG)
    with pytest.raises(ValueError, match="different configuration"):
        restore_checkpoint(str(d), ts, CFG.replace(gamma=0.9))
    for root, _, files in os.walk(d / str(step) / "state"):
        for f in files:
            with open(os.path.join(root, f), "wb") as fh:
                fh.write(b"garbage")
    with pytest.raises(ValueError, match="corrupt"):
        restore_checkpoint(str(d), ts, CFG)


def test_unfinished_save_never_replaces_last_good(trainer, tmp_path):
    tr, init, chunk = trainer
    ts = init(jax.random.key(0))
    ts, _ = chunk(ts)
    good = save_checkpoint(str(tmp_path), ts, CFG)
    # what a process killed mid-save leaves: a temporary directory of a later step
    later, _ = chunk(ts)
    save_checkpoint(str(tmp_path / "scratch"), later, CFG)
    src = tmp_path / "scratch" / str(int(later.iteration))
    tmp = tmp_path / f"{int(later.iteration)}.orbax-checkpoint-tmp-1234"
    shutil.copytree(src, tmp)
    for root, _, files in os.walk(tmp):
        for f in files[:1]:
            os.remove(os.path.join(root, f))
    assert latest_step(str(tmp_path)) == good
    _leaves_equal(restore_checkpoint(str(tmp_path), ts, CFG), ts)


@pytest.mark.slow
@pytest.mark.parametrize("writer", ["save_checkpoint", "Checkpointer"])
def test_kill_during_save_keeps_last_good(tmp_path, writer):
    import signal
    import subprocess
    import sys
    import time

    script = f"""
import jax
from jaxpole.rl.config import TrainConfig
from jaxpole.rl.train import make_train
from jaxpole.rl.checkpoint import Checkpointer, save_checkpoint
cfg = TrainConfig(**{CFG.to_dict()!r})
tr = make_train(cfg)
ts = jax.jit(tr.init)(jax.random.key(0))
ch = jax.jit(tr.chunk)
if {writer!r} == "Checkpointer":
    ckpt = Checkpointer({str(tmp_path)!r}, max_to_keep=50)
    save = lambda ts: ckpt.save(ts, cfg)
else:
    save = lambda ts: save_checkpoint({str(tmp_path)!r}, ts, cfg, max_to_keep=50)
while True:
    ts, _ = ch(ts)
    save(ts)
    print(int(ts.iteration), flush=True)
"""
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE)
    for _ in range(3):
        proc.stdout.readline()
    time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    tr = make_train(CFG)
    like = jax.jit(tr.init)(jax.random.key(0))
    step = latest_step(str(tmp_path))
    # printed 30: saved (synchronous), or started with 20 complete (background)
    assert step is not None and step >= (30 if writer == "save_checkpoint" else 20)
    ts = restore_checkpoint(str(tmp_path), like, CFG)
    assert int(ts.iteration) == step


def test_cli_writes_log_curves_figure_policy_and_resumes(tmp_path, capsys):
    from jaxpole.rl.cli import main

    out = tmp_path / "run"
    args = ["--task", "balance", "--set", "num_envs=4", "--set", "iterations=20",
            "--set", "chunk_iterations=10", "--set", "buffer_size=256", "--set",
            "warmup_steps=16", "--set", "batch_size=8", "--set", "hidden=[16, 16]",
            "--seed", "3", "--out", str(out), "--quiet"]
    assert main(args) == 0
    import json

    log = json.load(open(out / "config.json"))
    assert log["seeds"] == [3] and log["config"]["task"] == "balance"
    rows = open(out / "curves.csv").read().splitlines()
    assert rows[0].startswith("seed,iteration,env_steps") and len(rows) == 3
    assert (out / "curves.png").stat().st_size > 1000
    assert (out / "policy_seed3" / "balance.npz").is_file()
    with pytest.raises(FileExistsError, match="--resume"):
        main(args)
    assert main(args + ["--resume"]) == 0  # already complete: nothing to redo
    assert len(open(out / "curves.csv").read().splitlines()) == 3


def test_a_checkpoint_from_before_a_new_field_reads_it_as_its_default(
        trainer, tmp_path, monkeypatch):
    # A run checkpointed before `action_history` existed resumes under the default
    # (off); asking for it on resume is a configuration change, refused.
    tr, init, chunk = trainer
    ts = init(jax.random.key(0))
    full = TrainConfig.to_dict
    monkeypatch.setattr(TrainConfig, "to_dict", lambda self: {
        k: v for k, v in full(self).items() if k != "action_history"})
    save_checkpoint(str(tmp_path), ts, CFG)
    monkeypatch.setattr(TrainConfig, "to_dict", full)
    _leaves_equal(restore_checkpoint(str(tmp_path), ts, CFG), ts)
    with pytest.raises(ValueError, match=r"\['action_history'\]"):
        restore_checkpoint(str(tmp_path), ts, CFG.replace(action_history=True))


def test_a_checkpoint_from_before_a_new_state_field_restores(trainer, tmp_path):
    # Write the state as a checkpoint from before `EnvState.filter` and
    # `Transition.next_privileged` existed would hold it: those keys absent.
    import orbax.checkpoint as ocp

    from jaxpole.rl.checkpoint import _manager

    tr, init, chunk = trainer
    ts, _ = chunk(init(jax.random.key(5)))
    save_checkpoint(str(tmp_path / "new"), ts, CFG)
    with _manager(str(tmp_path / "new"), create=False) as mgr:
        raw = mgr.restore(10, args=ocp.args.Composite(
            state=ocp.args.StandardRestore(), config=ocp.args.JsonRestore()))
    state = raw["state"]
    state["env_state"].pop("filter", None)
    state["buffer"]["data"].pop("next_privileged", None)
    assert "filter" not in state["env_state"]
    with _manager(str(tmp_path / "old")) as mgr:
        mgr.save(10, args=ocp.args.Composite(
            state=ocp.args.StandardSave(state),
            config=ocp.args.JsonSave(raw["config"])))
    _leaves_equal(restore_checkpoint(str(tmp_path / "old"), ts, CFG), ts)
    # an array missing on disk is still an error
    state["buffer"]["data"].pop("reward")
    with _manager(str(tmp_path / "broken")) as mgr:
        mgr.save(10, args=ocp.args.Composite(
            state=ocp.args.StandardSave(state),
            config=ocp.args.JsonSave(raw["config"])))
    with pytest.raises(ValueError, match="does not match"):
        restore_checkpoint(str(tmp_path / "broken"), ts, CFG)


def test_progress_line_hand_values():
    from jaxpole.rl.cli import _progress_line

    summary = dict(episodes=32.0, mean_return=-491.66, success_rate=1.0,
                   crash_rate=0.0, epsilon=0.0101, validation_success=0.953)
    cfg = TrainConfig(task="swingup", iterations=15000, chunk_iterations=500)
    line = _progress_line(cfg, 14500, summary, 1086.6, 400.4, 13.8)
    assert line == ("[swingup] iter 14500/15000 episodes 32 return -491.7 success "
                    "1.00 crash 0.00 greedy 0.95 eps 0.010 steps/s 1,087 "
                    "(400 s, ~14 s left)")
    summary["validation_success"] = float("nan")  # not validated (yet)
    assert "greedy" not in _progress_line(cfg, 500, summary, 1.0, 1.0)
    assert _progress_line(cfg, 500, summary, 1.0, 1.0).endswith("(1 s)")
