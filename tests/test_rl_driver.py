"""The host driver (`jaxpole.rl.driver.run_training`) and its promises (issue 19):
never overwrite a run, never mislabel one, resume exactly from the newest intact
checkpoint, refuse bad output paths before compiling; and the files it writes."""

import csv
import json
import os
import shutil

import jax
import pytest

from jaxpole.rl import driver
from jaxpole.rl.driver import run_training
from tests._tiny import GROUP, QUIET, T, copy_run, no_compile, same, weights

pytestmark = GROUP


@pytest.fixture
def finished(tiny_finished):
    """A finished 100-iteration run of `T` (checkpoints at 50 and 100) and a
    50-iteration one of the same seed (shared: tests change only copies)."""
    return tiny_finished


def test_a_run_writes_its_record_curves_figure_checkpoints_and_last_policy(finished):
    full, _ = finished
    with open(os.path.join(full, "config.json")) as f:
        log = json.load(f)
    assert log["seeds"] == [0] and log["config"]["iterations"] == 100
    with open(os.path.join(full, "curves.csv")) as f:
        rows = list(csv.DictReader(f))
    assert [int(r["iteration"]) for r in rows] == [50, 100]
    assert os.path.isfile(os.path.join(full, "curves.png"))
    with open(os.path.join(full, "policy_seed0", "swingup.json")) as f:
        meta = json.load(f)
    assert meta["iteration"] == 100 and meta["seed"] == 0 and meta["hidden"] == [16, 16]
    from jaxpole.rl.checkpoint import steps

    assert steps(os.path.join(full, "checkpoints")) == [50, 100]


def test_reusing_an_out_that_holds_a_run_is_refused(finished, tmp_path, monkeypatch):
    out = copy_run(finished[0], tmp_path)
    no_compile(monkeypatch)
    for gone in ("checkpoints", None):  # with checkpoints, and without (issue 19.1)
        if gone:
            shutil.rmtree(os.path.join(out, gone))
        with pytest.raises(ValueError, match="already holds a run.*--resume.*"
                           "--overwrite"):
            run_training(T.replace(iterations=50), [0], out, **QUIET)
    assert same(weights(out), weights(finished[0]))  # nothing was touched


def test_overwrite_replaces_the_run_and_every_file_describes_the_new_one(
        finished, tmp_path):
    out = copy_run(finished[0], tmp_path)
    run_training(T.replace(iterations=50), [0], out, overwrite=True, **QUIET)
    assert same(weights(out), weights(finished[1]))
    with open(os.path.join(out, "config.json")) as f:
        assert json.load(f)["config"]["iterations"] == 50
    with open(os.path.join(out, "curves.csv")) as f:
        assert [int(r["iteration"]) for r in csv.DictReader(f)] == [50]


def test_resume_continues_exactly_and_refuses_another_seed_or_config(
        finished, tmp_path, monkeypatch):
    full, half = finished
    out = copy_run(half, tmp_path)
    with pytest.raises(ValueError, match="seeds \\[0\\], not \\[1\\]"):
        run_training(T, [1], out, resume=True, **QUIET)
    with pytest.raises(ValueError, match="fields \\['gamma'\\] differ"):
        run_training(T.replace(gamma=0.9), [0], out, resume=True, **QUIET)
    run_training(T, [0], out, resume=True, **QUIET)  # 50 -> 100
    assert same(weights(out), weights(full))  # = the uninterrupted run
    with open(os.path.join(out, "curves.csv")) as f:  # training time continues
        walls = [float(r["wall_s"]) for r in csv.DictReader(f)]
    assert walls[1] > walls[0] > 0
    with open(os.path.join(out, "config.json")) as f:
        log = json.load(f)
    assert log["resumed_from"] == 50 and log["config"]["iterations"] == 100
    with open(os.path.join(out, "curves.csv")) as f:
        assert [int(r["iteration"]) for r in csv.DictReader(f)] == [50, 100]
    # a finished 100-iteration run cannot be "resumed" to 50 (issue 19.2)
    no_compile(monkeypatch)
    with pytest.raises(ValueError, match="iterations=N with N >= 100"):
        run_training(T.replace(iterations=50), [0], out, resume=True, **QUIET)


def test_resume_falls_back_to_the_newest_intact_checkpoint(finished, tmp_path):
    full, _ = finished
    out = copy_run(full, tmp_path)
    os.makedirs(os.path.join(out, "checkpoints", "999"))  # stray: not a checkpoint
    newest = os.path.join(out, "checkpoints", "100", "state")
    for root, _, files in os.walk(newest):  # truncate every data file of step 100
        for name in files:
            if name not in ("commit_success.txt",):
                open(os.path.join(root, name), "w").close()
    said = []
    run_training(T, [0], out, resume=True, progress=False, log=said.append)
    text = "\n".join(said)
    assert "skipping checkpoint step 100" in text and "step 50" in text
    assert "999" not in text
    assert same(weights(out), weights(full))  # 50 -> 100 again, same bits
    from jaxpole.rl.checkpoint import steps

    assert steps(os.path.join(out, "checkpoints")) == [50, 100]  # 100 rewritten


def test_resuming_nothing_is_an_error(tmp_path, monkeypatch):
    no_compile(monkeypatch)
    with pytest.raises(ValueError, match="nothing to resume"):
        run_training(T, [0], str(tmp_path / "new"), resume=True, **QUIET)
    os.makedirs(tmp_path / "stray" / "checkpoints" / "999")
    with pytest.raises(ValueError, match="nothing to resume"):
        run_training(T, [0], str(tmp_path / "stray"), resume=True, **QUIET)


def test_bad_output_paths_and_seeds_are_refused_before_compiling(tmp_path,
                                                                 monkeypatch):
    no_compile(monkeypatch)
    (tmp_path / "ckfile").mkdir()
    (tmp_path / "ckfile" / "checkpoints").write_text("")
    with pytest.raises(ValueError, match="checkpoints' is a file"):
        run_training(T, [0], str(tmp_path / "ckfile"), **QUIET)
    (tmp_path / "afile").write_text("")
    with pytest.raises(ValueError, match="is a file, not a directory"):
        run_training(T, [0], str(tmp_path / "afile"), **QUIET)
    with pytest.raises(ValueError, match="not a writable directory"):
        run_training(T, [0], str(tmp_path / "afile" / "sub"), **QUIET)
    for seed in (2**70, -1, 1.5, True):
        with pytest.raises(ValueError, match="seed .* is invalid"):
            run_training(T, [seed], str(tmp_path / "s"), **QUIET)
    with pytest.raises(ValueError, match="exclude each other"):
        run_training(T, [0], str(tmp_path / "s"), resume=True, overwrite=True,
                     **QUIET)
    with pytest.raises(ValueError, match="--checkpoint-every"):
        run_training(T, [0], str(tmp_path / "s"), checkpoint_every=-1, **QUIET)


def test_progress_line_hand_values():
    summary = dict(episodes=3, mean_return=-12.5, success_rate=0.5, crash_rate=0.25,
                   epsilon=0.5, validation_success=0.75)
    line = driver._progress_line(T, 50, summary, 1234.0, 10.0, 10.0)
    assert line == ("[swingup] iter 50/100 episodes 3 return -12.5 success 0.50 "
                    "crash 0.25 greedy 0.75 eps 0.500 steps/s 1,234 (10 s, ~10 s "
                    "left)")


def test_validation_curve_and_the_optional_keep_best_export(tmp_path):
    out = str(tmp_path / "v")
    said = []
    run_training(T.replace(iterations=150),
                 [0], out, log=said.append,
                 validation=driver.Validation(plants=4, keep_best=True, start=100))
    where = jax.config.jax_compilation_cache_dir or "memory"
    assert any(s.endswith("compiling ... (one program per shape; cached in "
                          f"{where})") for s in said)
    with open(os.path.join(out, "curves.csv")) as f:
        rows = list(csv.DictReader(f))
    assert rows[0].get("validation_success") in ("", None)  # before start: none
    rows = rows[1:]
    scores = [float(r["validation_success"]) for r in rows]
    with open(os.path.join(out, "policy_seed0", "swingup_best.json")) as f:
        best = json.load(f)
    assert best["selected"]["validation_success"] == max(scores)
    assert best["iteration"] == max(int(r["iteration"]) for r in rows
                                    if float(r["validation_success"]) == max(scores))
    # validation_s: the scoring seconds inside wall_s, i.e. of the chunks before
    spent = [float(r["validation_s"]) for r in rows]
    walls = [float(r["wall_s"]) for r in rows]
    assert spent[0] == 0.0 and spent[-1] > 0.0  # the first validation ends row 1
    assert all(a <= b for a, b in zip(spent, spent[1:], strict=False))
    assert all(0.0 <= v < w for v, w in zip(spent, walls, strict=True))


def test_a_resumed_run_that_grows_moves_its_cooldown_to_the_new_end():
    from jaxpole.rl.train import make_train

    cfg = T.replace(actor_cooldown=0.5)
    ts = jax.jit(make_train(cfg).init)(jax.random.key(0))
    assert (float(ts.hyper.cooldown_start), float(ts.hyper.cooldown_end)) == (50, 100)
    grown = driver._schedule_to(ts, cfg.replace(iterations=200))
    assert (float(grown.hyper.cooldown_start),
            float(grown.hyper.cooldown_end)) == (100, 200)
    stacked = jax.tree_util.tree_map(lambda x: jax.numpy.stack([x, x]), ts)
    assert driver._schedule_to(stacked, cfg).hyper.cooldown_end.shape == (2,)


def test_several_seeds_run_side_by_side_each_as_if_alone_and_resume(finished,
                                                                    tmp_path):
    full, _ = finished
    out = str(tmp_path / "two")
    ts, rows = run_training(T.replace(iterations=50), [3, 0], out, **QUIET)
    assert ts.iteration.tolist() == [50, 50]  # stacked, as a checkpoint holds it
    assert [r["seed"] for r in rows] == [3, 0]
    run_training(T, [3, 0], out, resume=True, **QUIET)  # 50 -> 100, both seeds
    assert same(weights(out, seed=0), weights(full))  # = seed 0 trained alone
    assert not same(weights(out, seed=3), weights(full))
    with open(os.path.join(out, "curves.csv")) as f:
        assert [(int(r["seed"]), int(r["iteration"])) for r in csv.DictReader(f)] == [
            (3, 50), (0, 50), (3, 100), (0, 100)]


def test_a_training_run_stepped_by_hand_is_run_training(finished, tmp_path):
    # the pieces run_training is made of give its bits; a finished run refuses
    # another step
    with driver.TrainingRun(T, [0], str(tmp_path / "byhand"), **QUIET) as run:
        while not run.done:
            run.step()
        _, rows = run.finish()
        with pytest.raises(RuntimeError, match="has done its 100 iterations"):
            run.step()
    assert [r["iteration"] for r in rows] == [50, 100]
    assert same(weights(str(tmp_path / "byhand")), weights(finished[0]))
