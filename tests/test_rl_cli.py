"""`jaxpole train` and ``python -m jaxpole.rl.pair_cli``: the command lines only parse,
and every misuse is a one-line ``ValueError`` (or argparse's usage error) before any
training (issue 19)."""

import argparse
import json

import pytest

from jaxpole.rl import cli


def _args(*argv):
    p = argparse.ArgumentParser()
    cli.register(p.add_subparsers())
    return p.parse_args(["train", *argv])


@pytest.mark.parametrize("argv,match", [
    (["--set", "bogus=1"], r"unknown TrainConfig field\(s\) \['bogus'\]"),
    (["--set", "env.bogus=1"], r"\['env.bogus'\]"),
    (["--set", "num_envs=abc"], "TrainConfig.num_envs = 'abc' is invalid"),
    (["--set", "num_envs=8.5"], "TrainConfig.num_envs = 8.5"),
    (["--set", "hidden=7"], "TrainConfig.hidden = 7"),
    (["--set", "gamma=[1, 2]"], "TrainConfig.gamma"),
    (["--set", "env.obs_history=0"], "EnvConfig.obs_history = 0"),
    (["--set", "nonsense"], "--set expects FIELD=VALUE"),
    (["--set", "env=3"], "TrainConfig.env"),
])
def test_bad_fields_are_one_line_errors(argv, match):
    with pytest.raises(ValueError, match=match):
        cli.build_config(_args("--out", "x", *argv))


def test_a_config_file_that_does_not_parse_is_named(tmp_path):
    bad = tmp_path / "cfg.json"
    bad.write_text('{"num_envs": 8,')
    with pytest.raises(ValueError, match="cfg.json' is not valid JSON"):
        cli.build_config(_args("--out", "x", "--config", str(bad)))
    with pytest.raises(ValueError, match="cannot be read"):
        cli.build_config(_args("--out", "x", "--config", str(tmp_path / "none")))
    (tmp_path / "list.json").write_text("[1]")
    with pytest.raises(ValueError, match="must hold a JSON object"):
        cli.build_config(_args("--out", "x", "--config", str(tmp_path / "list.json")))


def test_config_sources_apply_in_order(tmp_path):
    f = tmp_path / "c.json"
    f.write_text(json.dumps({"num_envs": 16, "env": {"obs_history": 2}}))
    c = cli.build_config(_args("--out", "x", "--task", "swingup", "--config",
                               str(f), "--set", "env.noise_variance=0.5"))
    assert c.num_envs == 16 and c.env.obs_history == 2
    assert c.env.noise_variance == 0.5 and c.twin_critic  # the recipe's
    assert cli.build_config(_args("--out", "x", "--task", "balance")).task == "balance"


def test_a_huge_seed_and_keep_best_without_validation_are_refused(tmp_path):
    with pytest.raises(ValueError, match="seed 1180591620717411303424 is invalid"):
        cli.main(["--out", str(tmp_path / "o"), "--seed", str(2**70), "--quiet"])
    with pytest.raises(ValueError, match="--keep-best needs --validate"):
        cli.main(["--out", str(tmp_path / "o"), "--keep-best"])


def test_pair_refuses_bad_arguments_before_training(tmp_path, monkeypatch, capsys):
    from jaxpole.rl import pair, pair_cli

    monkeypatch.setattr(pair, "train_pair", lambda *a, **k: pytest.fail("trained"))
    with pytest.raises(SystemExit) as e:
        pair_cli.main(["0", str(tmp_path / "out"), "--n", "-5"])
    assert e.value.code == 2 and "--n -5 is invalid" in capsys.readouterr().err


def test_pair_checks_seed_and_out_before_training(tmp_path, monkeypatch):
    from jaxpole.rl import driver, pair

    monkeypatch.setattr(driver, "run_training", lambda *a, **k: pytest.fail("ran"))
    with pytest.raises(ValueError, match="seed -1 is invalid"):
        pair.train_pair(-1, str(tmp_path / "p"))
    (tmp_path / "p" / "swingup").mkdir(parents=True)
    (tmp_path / "p" / "swingup" / "curves.csv").write_text("")
    with pytest.raises(ValueError, match="already holds a run"):
        pair.train_pair(0, str(tmp_path / "p"))
    with pytest.raises(ValueError, match="recipe 'long' is unknown"):
        pair.train_pair(0, str(tmp_path / "q"), recipe="long")


def test_a_negative_validate_from_is_refused(tmp_path):
    with pytest.raises(ValueError, match="--validate-from -1 is invalid"):
        cli.main(["--out", str(tmp_path / "o"), "--validate", "8",
                  "--validate-from", "-1"])
