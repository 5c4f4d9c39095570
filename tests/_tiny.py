"""The tiny training run the RL tests share, and their helpers for its files.

One config (`T`) for every test that trains a tiny swing-up run: equal configs
lower to equal programs, so `jaxpole.cache.compile_once` compiles the chunk once
per test process. The tests that use it carry ``pytest.mark.xdist_group("tiny")``
(`GROUP`): under ``pytest -n N --dist loadgroup`` they run in one worker, which
compiles it once and trains the finished runs of `finished_runs` once (the
session fixture ``tiny_finished`` in ``tests/conftest.py``). ``make test`` uses
``--dist load`` (measured faster on 2 cores: the group kept one worker busy while
the other idled), where each worker builds them once.
"""

import os
import shutil

import numpy as np
import pytest

from jaxpole.rl.config import TrainConfig

# 100 iterations of 8 envs in 2 chunks of 50, updates from iteration 8 on
T = TrainConfig(num_envs=8, iterations=100, chunk_iterations=50, warmup_steps=64,
                buffer_size=4096, batch_size=32, updates_per_step=4, hidden=(16, 16))
QUIET = dict(progress=False)
GROUP = pytest.mark.xdist_group("tiny")


def finished_runs(base: str) -> tuple[str, str]:
    """Train `T` with seed 0 under ``base/full`` (checkpoints at 50 and 100) and its
    first 50 iterations under ``base/half``; returns the two folders."""
    from jaxpole.rl.driver import run_training

    full, half = os.path.join(base, "full"), os.path.join(base, "half")
    run_training(T, [0], full, **QUIET)
    run_training(T.replace(iterations=50), [0], half, **QUIET)
    return full, half


def weights(out: str, seed: int = 0, task: str = "swingup") -> dict:
    """The last exported actor of run folder ``out`` (name -> array)."""
    with np.load(os.path.join(out, f"policy_seed{seed}", f"{task}.npz")) as z:
        return {k: z[k] for k in z.files}


def same(a: dict, b: dict) -> bool:
    """Two `weights` dicts hold the same arrays, bit for bit."""
    return a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)


def copy_run(src: str, tmp_path, name: str = "run") -> str:
    """A copy of run folder ``src`` under ``tmp_path`` (tests change the copy, never
    the shared run)."""
    dst = str(tmp_path / name)
    shutil.copytree(src, dst)
    return dst


def no_compile(monkeypatch) -> None:
    """Make building a trainer fail loudly: what is refused must be refused before
    it compiles."""
    import jaxpole.rl.train as train

    def boom(*a, **k):
        raise AssertionError("reached the trainer although the input was refused")

    monkeypatch.setattr(train, "make_train", boom)
