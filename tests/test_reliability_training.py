"""Reliability of training (issue 32): every check before anything is deleted or
written, one run per output folder, verified checkpoints, no run that trains
nothing, actors refused in a role their metadata contradicts, one-line errors
(rc 2) with stderr kept to the message, resumable pair runs."""

import csv
import json
import os
import shutil
import subprocess
import sys

import numpy as np
import pytest

from jaxpole import cli as top
from jaxpole import memory
from jaxpole.rl import checkpoint as ck
from jaxpole.rl.driver import OutDirLock, TrainingRun, Validation, run_training
from tests._tiny import GROUP, QUIET, T, copy_run, no_compile, same, weights

pytestmark = GROUP
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _tree(path):
    """Every file under ``path`` with its bytes (what a refused command must not
    change)."""
    out = {}
    for root, _, files in os.walk(path):
        for name in files:
            p = os.path.join(root, name)
            with open(p, "rb") as f:
                out[os.path.relpath(p, path)] = f.read()
    return out


def _config_file(tmp_path, config=T):
    path = tmp_path / "c.json"
    path.write_text(config.to_json())
    return str(path)


def _train_cli(capsys, *argv):
    """``jaxpole train ARGV --balancer none``: (rc, stderr lines)."""
    capsys.readouterr()
    try:
        rc = top.main(["train", *argv, "--balancer", "none"])
    except SystemExit as e:
        rc = e.code
    return rc, [line for line in capsys.readouterr().err.splitlines() if line]


@pytest.fixture
def finished(tiny_finished):
    """A finished 100-iteration run of `T` (checkpoints at 50 and 100) and its first
    half (shared: tests change only copies)."""
    return tiny_finished


# --- data lost: every check before any deletion or write -------------------------


def test_overwrite_with_a_bad_value_deletes_nothing(finished, tmp_path, capsys,
                                                    monkeypatch):
    out = copy_run(finished[0], tmp_path)
    before = _tree(out)
    cfg = _config_file(tmp_path)
    rc, err = _train_cli(capsys, "--config", cfg, "--overwrite", "--validate", "-5",
                         "--out", out, "--quiet")
    assert rc == 2 and len(err) == 1 and "--validate -5 is invalid" in err[0]
    assert _tree(out) == before
    # the library alike: a bad validation, a bad checkpoint_every, a run too big
    # for memory (checked after the trainer is built) are all refused first
    with pytest.raises(ValueError, match="--validate 0 is invalid"):
        Validation(plants=0)
    with pytest.raises(ValueError, match="--checkpoint-every"):
        run_training(T, [0], out, overwrite=True, checkpoint_every=-2, **QUIET)
    monkeypatch.setattr(memory, "available_memory", lambda: 10_000)
    with pytest.raises(ValueError, match="buffer_size = 4096 .* needs about"):
        run_training(T, [0], out, overwrite=True, **QUIET)
    assert _tree(out) == before


def test_resume_of_a_missing_folder_creates_nothing(tmp_path, monkeypatch):
    no_compile(monkeypatch)
    new = tmp_path / "a" / "new"
    with pytest.raises(ValueError, match="nothing to resume.*does not exist"):
        run_training(T, [0], str(new), resume=True, **QUIET)
    assert not (tmp_path / "a").exists()
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match="nothing to resume"):
        run_training(T, [0], str(tmp_path / "empty"), resume=True, **QUIET)
    assert os.listdir(tmp_path / "empty") == []


def test_the_training_memory_is_checked_before_compiling(tmp_path, monkeypatch):
    from jaxpole.rl.train import make_train, state_bytes

    # the buffer's entry: obs and next_obs (5 features each), action, reward,
    # terminated: 13 float32
    total, per = state_bytes(make_train(T))
    assert per == 13 * 4 and total > 4096 * per
    # 1e9 transitions of 52 bytes: about 52 GB per copy, refused at once
    monkeypatch.setattr(memory, "available_memory", lambda: 8 * 10**9)
    out, said = tmp_path / "big", []
    with pytest.raises(ValueError, match=r"buffer_size = 1000000000 with 1 seed\(s\) "
                       r"needs about 104\.0 GB .* 8\.0 GB available; allowed: "
                       r"buffer_size <= 7692\d{4} here"):
        run_training(T.replace(buffer_size=10**9), [0], str(out), log=said.append)
    assert not out.exists() and not any("compiling" in s for s in said)
    # two seeds need twice that
    with pytest.raises(ValueError, match="with 2 seed"):
        run_training(T.replace(buffer_size=10**8), [0, 1], str(out), **QUIET)


# --- runs mislabelled: one run per folder ------------------------------------------


def test_a_folder_is_owned_by_one_run_at_a_time(tmp_path):
    out = str(tmp_path / "cc")
    with TrainingRun(T.replace(iterations=50), [0], out, **QUIET) as first:
        # a second run in the same folder, even one told to overwrite, is refused
        # before it touches anything, naming the owner
        before = _tree(out)
        for kw in (dict(overwrite=True), dict(resume=True), {}):
            with pytest.raises(ValueError, match=f"in use by another run \\(pid "
                               f"{os.getpid()}"):
                TrainingRun(T.replace(iterations=50), [1], out, **QUIET, **kw)
        assert _tree(out) == before
        while not first.done:
            first.step()
        first.finish()
    with open(os.path.join(out, "config.json")) as f:
        assert json.load(f)["seeds"] == [0]
    # given up at the end: the folder can be owned again, its checkpoint kept (that
    # such a run resumes exactly: test_rl_driver's resume tests)
    OutDirLock(out).release()
    assert ck.steps(os.path.join(out, "checkpoints")) == [50]


def test_the_lock_is_held_across_processes_and_released_by_exit(tmp_path):
    out = str(tmp_path / "cc")
    code = ("import sys; from jaxpole.rl.driver import OutDirLock; "
            f"lock = OutDirLock({out!r}); print('locked', flush=True); "
            "sys.stdin.read()")
    proc = subprocess.Popen([sys.executable, "-c", code], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, text=True, cwd=ROOT)
    try:
        assert proc.stdout.readline().strip() == "locked"
        with pytest.raises(ValueError, match=f"'{out}' is in use by another run "
                           f"\\(pid {proc.pid}"):
            OutDirLock(out)
    finally:
        proc.stdin.close()
        proc.wait()
    OutDirLock(out).release()  # the owner's exit gave it up


def test_seed_and_seeds_together_are_refused(capsys, tmp_path):
    rc, err = _train_cli(capsys, "--seed", "5", "--seeds", "0", "1", "--out",
                         str(tmp_path / "o"))
    assert rc == 2 and len(err) == 1
    assert "--seeds: not allowed with argument --seed" in err[0]
    assert not (tmp_path / "o").exists()


# --- silent plausible answers --------------------------------------------------------


def test_a_flipped_block_in_the_newest_checkpoint_is_caught_and_skipped(
        finished, tmp_path):
    full, _ = finished
    out = copy_run(full, tmp_path)
    data = []  # the array data of step 100 (orbax's ocdbt data files)
    for root, _, files in os.walk(os.path.join(out, "checkpoints", "100", "state")):
        data += [os.path.join(root, f) for f in files
                 if os.path.basename(root) == "d"]
    target = max(data, key=os.path.getsize)
    raw = bytearray(open(target, "rb").read())
    mid = len(raw) // 2
    raw[mid:mid + 64] = bytes(b ^ 0xFF for b in raw[mid:mid + 64])
    open(target, "wb").write(raw)
    said = []
    run_training(T, [0], out, resume=True, progress=False, log=said.append)
    text = "\n".join(said)
    assert "skipping checkpoint step 100" in text and "checksum" in text
    assert "resumed from checkpoint step 50" in text
    assert same(weights(out), weights(full))  # 50 -> 100 again, the same bits


@pytest.mark.parametrize("changes,match", [
    (dict(buffer_size=100, warmup_steps=200), "warmup_steps = 200 .* <= buffer_size"),
    (dict(warmup_steps=801), "iterations = 100 is invalid: is too short: its 800"),
    (dict(n_step=3, warmup_steps=785), "its 784 stored"),
    (dict(num_envs=1, batch_size=101, warmup_steps=0), "max.* = 101"),
])
def test_a_run_that_could_never_update_is_refused(changes, match, capsys, tmp_path):
    with pytest.raises(ValueError, match=match):
        T.replace(**changes)
    # the boundary trains: the buffer reaches the threshold at the last iteration
    T.replace(warmup_steps=800)
    T.replace(n_step=3, warmup_steps=784)
    rc, err = _train_cli(capsys, "--config", _config_file(tmp_path), "--set",
                         "buffer_size=100", "--set", "warmup_steps=200", "--set",
                         "batch_size=32", "--out", str(tmp_path / "o"))
    assert rc == 2 and len(err) == 1 and "warmup_steps = 200" in err[0]
    assert not (tmp_path / "o").exists()


def _export(tmp_path, name, task):
    """The shipped actor of ``name`` exported under tmp_path with ``task`` in its
    metadata."""
    from jaxpole.rl.policy import SHIPPED

    src = os.path.join(SHIPPED, name)
    params, meta = ck.load_actor(src)
    prefix = str(tmp_path / "pol" / name)
    ck.export_policy(prefix, params, dict(meta, task=task))
    return prefix


def test_an_actor_whose_metadata_contradicts_its_role_is_refused(tmp_path):
    from jaxpole.rl.envs import load_balancer
    from jaxpole.rl.policy import load_actor_checked, load_policy

    # a swing-up actor as the hand-over balancer
    swing = _export(tmp_path, "swingup", "swingup")
    with pytest.raises(ValueError, match=r"swingup.json'.*task = 'swingup'.*as the "
                       "balance actor"):
        load_balancer(swing)
    # a folder whose swingup.json says balance
    _export(tmp_path, "swingup", "balance")
    _export(tmp_path, "balance", "balance")
    with pytest.raises(ValueError, match=r"pol/swingup.json'.*task = 'balance'.*"
                       "as the swingup actor"):
        load_policy(str(tmp_path / "pol"))
    # the right roles load; without a role any task does
    _export(tmp_path, "swingup", "swingup")
    load_policy(str(tmp_path / "pol"))
    assert load_actor_checked(swing, "swingup")[1]["task"] == "swingup"
    assert load_actor_checked(swing)[1]["task"] == "swingup"
    with pytest.raises(ValueError, match="task = 'walk' is invalid"):
        load_actor_checked(swing, "walk")


# --- tracebacks and cryptic errors -------------------------------------------------


def test_a_diverging_run_is_one_line_and_keeps_its_last_good_checkpoint(
        tmp_path, capsys):
    # updates start at iteration 59 (480 transitions), in the second chunk, with
    # rates that blow the weights up at once
    cfg = _config_file(tmp_path, T.replace(warmup_steps=480, actor_lr=1e30,
                                           critic_lr=1e30))
    out = str(tmp_path / "nan")
    rc, err = _train_cli(capsys, "--config", cfg, "--out", out)
    assert rc == 2 and err[-1].startswith("jaxpole train: error: [swingup] training "
                                          "diverged at iteration ")
    it = int(err[-1].split("diverged at iteration ")[1].split()[0])
    assert 59 <= it < 100
    assert "non-finite loss (critic loss" in err[-1]
    assert "checkpoints up to step 50 are kept" in err[-1]
    assert "critic_lr = 1e+30" in err[-1] and "--overwrite" in err[-1]
    assert not any("Traceback" in line for line in err)
    assert ck.steps(os.path.join(out, "checkpoints")) == [50]
    with open(os.path.join(out, "curves.csv")) as f:
        assert [r["iteration"] for r in csv.DictReader(f)] == ["50"]


def test_a_damaged_curves_file_is_named_before_compiling(finished, tmp_path,
                                                         monkeypatch):
    out = copy_run(finished[1], tmp_path)
    curves = os.path.join(out, "curves.csv")
    good = open(curves).read()
    no_compile(monkeypatch)
    header, row = (line.split(",") for line in good.splitlines()[:2])
    row[header.index("iteration")] = "fifty"
    for text, match in [
        ("garbage\n1,2\n", r"curves.csv' line 1: not a run's curves"),
        (",".join(header) + "\n" + ",".join(row) + "\n",
         r"curves.csv' line 2: iteration = 'fifty' is not a number"),
        (good + "0,1\n", r"curves.csv' line 3: 2 values for the"),
        ("", r"curves.csv' line 1: not a run's curves"),
    ]:
        with open(curves, "w") as f:
            f.write(text)
        with pytest.raises(ValueError, match=match):
            run_training(T, [0], out, resume=True, **QUIET)
    with open(curves, "wb") as f:
        f.write(b"seed,iteration\n\xff\xfe\n")
    with pytest.raises(ValueError, match="curves.csv' cannot be read"):
        run_training(T, [0], out, resume=True, **QUIET)


def test_damaged_checkpoints_leave_only_the_message_on_stderr(finished, tmp_path):
    out = copy_run(finished[0], tmp_path)
    for step in ck.steps(os.path.join(out, "checkpoints")):
        for root, _, files in os.walk(os.path.join(out, "checkpoints", str(step))):
            for name in files:
                if name != "_CHECKPOINT_METADATA":
                    open(os.path.join(root, name), "w").close()
    cfg = _config_file(tmp_path)
    env = dict(os.environ, JAXPOLE_CACHE_DIR="off")
    env.pop("JAXPOLE_DEBUG", None)
    cmd = [sys.executable, "-m", "jaxpole", "train", "--config", cfg, "--resume",
           "--out", out, "--balancer", "none"]
    r = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=ROOT)
    lines = [line for line in r.stderr.splitlines() if line.strip()]
    assert r.returncode == 2, r.stderr[-2000:]
    assert lines[-1].startswith("jaxpole train: error: no intact checkpoint")
    # besides the message: one line per checkpoint skipped, nothing of orbax's
    assert len(lines) == 3, r.stderr[-3000:]
    assert [line.split(":")[0] for line in lines[:2]] == [
        "skipping checkpoint step 100", "skipping checkpoint step 50"]
    r = subprocess.run([*cmd, "--debug"], capture_output=True, text=True, env=env,
                       cwd=ROOT)
    assert r.returncode == 2 and "Traceback" in r.stderr  # --debug shows it all


def test_a_full_disk_is_one_line_naming_the_checkpoints(tmp_path):
    import shlex

    cfg = _config_file(tmp_path, T.replace(iterations=50))
    out = tmp_path / "full"
    env = dict(os.environ, JAXPOLE_CACHE_DIR="off")
    env.pop("JAXPOLE_DEBUG", None)
    cmd = [sys.executable, "-m", "jaxpole", "train", "--config", cfg, "--out",
           str(out), "--balancer", "none", "--quiet"]
    # files of at most 16 KB (a checkpoint's data files are larger): the writes
    # fail as on a full disk
    r = subprocess.run(["sh", "-c", "ulimit -f 16 && exec " + shlex.join(cmd)],
                       capture_output=True, text=True, env=env, cwd=ROOT)
    lines = [line for line in r.stderr.splitlines() if line.strip()]
    assert r.returncode == 2, r.stderr[-3000:]
    # one line naming the checkpoint being written (orbax's error, or ours where
    # its error names no file) and the cause
    assert len(lines) == 1, r.stderr[-3000:]
    assert lines[0].startswith("jaxpole train: error: ")
    assert str(out / "checkpoints") in lines[0] and "File too large" in lines[0]
    assert not [f for _, _, files in os.walk(out) for f in files
                if f.startswith(".jaxpole-tmp-")]


def test_the_pair_cli_reports_errors_in_one_line(tmp_path, capsys):
    from jaxpole.rl import pair_cli

    rc = pair_cli.main(["0", str(tmp_path / "none"), "--resume"])
    err = [line for line in capsys.readouterr().err.splitlines() if line]
    assert rc == 2 and len(err) == 1
    assert err[0].startswith("python -m jaxpole.rl.pair_cli: error: nothing to resume")
    assert not (tmp_path / "none").exists()
    with pytest.raises(SystemExit) as e:
        pair_cli.main(["0", str(tmp_path / "x"), "--resume", "--overwrite"])
    assert e.value.code == 2


def test_checkpoints_are_complete_on_disk_and_record_their_checksum(finished):
    full, _ = finished
    for step in (50, 100):
        with open(os.path.join(full, "checkpoints", str(step), "record",
                               "metadata")) as f:
            record = json.load(f)
        assert len(record[ck.CHECKSUM]) == 64 and record["seeds"] == [0]
    assert not [f for root, _, files in os.walk(full) for f in files
                if ".tmp" in f or f.startswith(".jaxpole-tmp-")]


def _tiny_pair():
    from jaxpole.rl import recipes

    small = {task: cfg.replace(num_envs=8, iterations=100, chunk_iterations=25,
                               warmup_steps=64, buffer_size=4096, batch_size=32,
                               updates_per_step=2, hidden=(16, 16))
             for task, cfg in recipes.get().configs().items()}
    small["swingup"] = small["swingup"].replace(
        iterations=75, env=dict(start=dict(theta=[-0.1, 0.1])))
    return small


def test_an_interrupted_pair_resumes_exactly(tmp_path):
    from jaxpole.rl.pair import train_pair

    small = _tiny_pair()  # balance 4 chunks, swing-up 3 chunks 2 behind: 5 steps
    kw = dict(configs=small, lag=2, progress=False)
    whole = train_pair(0, str(tmp_path / "whole"), **kw)
    out = str(tmp_path / "cut")
    ckpts = {task: os.path.join(out, task, "checkpoints")
             for task in ("balance", "swingup")}
    assert train_pair(0, out, max_steps=4, **kw) is None  # killed after step 3
    assert ck.steps(ckpts["balance"]) == [50, 75, 100]
    assert ck.steps(ckpts["swingup"]) == [25, 50]
    # the swing-up run's last save lost (killed between the two runs' saves):
    # both go back to the step they share, the balancer to 75 behind which the
    # swing-up run's chunk 2 trains
    shutil.rmtree(os.path.join(ckpts["swingup"], "50"))
    info = train_pair(0, out, resume=True, **kw)
    for task in ("balance", "swingup"):
        with np.load(whole[task] + ".npz") as a, np.load(info[task] + ".npz") as b:
            assert a.files == b.files
            assert all(np.array_equal(a[k], b[k]) for k in a.files), task
        with open(os.path.join(out, task, "curves.csv")) as f:
            iters = [int(r["iteration"]) for r in csv.DictReader(f)]
        assert iters == list(range(25, small[task].iterations + 1, 25))
    with open(os.path.join(out, "swingup", "config.json")) as f:
        assert json.load(f)["resumed_from"] == 25
    with pytest.raises(ValueError, match="exclude each other"):
        train_pair(0, out, resume=True, overwrite=True, **kw)
