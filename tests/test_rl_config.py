"""`TrainConfig` / `EnvConfig` (`jaxpole.rl.config`): validation messages naming the
field, refused unknown fields, a JSON file that does not parse named, the static key
that decides which runs share a compiled program."""

import json

import numpy as np
import pytest

from jaxpole.rl.config import EnvConfig, TrainConfig, paper_config


@pytest.mark.parametrize("field,value,match", [
    ("num_envs", 0, "TrainConfig.num_envs = 0 is invalid: must be a positive int"),
    ("num_envs", "8", "TrainConfig.num_envs = '8'"),
    ("gamma", 1.5, "TrainConfig.gamma = 1.5 is invalid: must lie in"),
    ("tau", float("nan"), "TrainConfig.tau"),
    ("actor_lr", -1.0, "TrainConfig.actor_lr"),
    ("hidden", (), "TrainConfig.hidden"),
    ("hidden", 5, "TrainConfig.hidden"),
    ("noise", "pink", "TrainConfig.noise"),
    ("task", "walk", "TrainConfig.task"),
    ("twin_critic", 1, "TrainConfig.twin_critic"),
    ("mirror", "yes", "TrainConfig.mirror = 'yes' is invalid: must be true or false"),
    ("policy_delay", 3, "must divide updates_per_step"),
    ("batch_size", 2_000_000, "must be <= buffer_size"),
    ("iterations", 150, "multiple of chunk_iterations"),
    ("env", 5, "TrainConfig.env"),
    ("actor_cooldown", -0.1, "TrainConfig.actor_cooldown = -0.1 is invalid: must be a "
                             "fraction of the iterations in \\[0, 1\\)"),
    ("actor_cooldown", 1.0, "TrainConfig.actor_cooldown = 1.0"),
    ("actor_cooldown", "0.2", "TrainConfig.actor_cooldown = '0.2'"),
])
def test_config_validation_messages(field, value, match):
    with pytest.raises(ValueError, match=match):
        TrainConfig(**{field: value})


@pytest.mark.parametrize("field,value,match", [
    ("obs_history", 0, "EnvConfig.obs_history"),
    ("noise_variance", -0.1, "EnvConfig.noise_variance"),
    ("sensor_noise_std", [0.1, 0.1, 0.1], "EnvConfig.sensor_noise_std .* 4 finite"),
    ("sensor_noise_std", [0.0, 0.01, -1e-3, 0.05], "EnvConfig.sensor_noise_std"),
    ("sensor_noise_std", [0.0, float("nan"), 0.0, 0.0], "EnvConfig.sensor_noise_std"),
    ("sensor_noise_std", "lab", "EnvConfig.sensor_noise_std"),
    ("start", {"phi": [0, 1]}, "names must be among"),
    ("start", {"theta": [1, 0]}, "lo <= hi"),
    ("start", {"theta": [0, float("inf")]}, "finite"),
    ("start", "up", "EnvConfig.start"),
    ("hanging_starts", -0.1, "EnvConfig.hanging_starts = -0.1 is invalid: must be a "
                             "fraction in \\[0, 1\\]"),
    ("hanging_starts", 1.5, "EnvConfig.hanging_starts"),
    ("hanging_starts", float("nan"), "EnvConfig.hanging_starts"),
    ("hanging_starts", "0.2", "EnvConfig.hanging_starts"),
    ("filtered_episodes", 1.5, "EnvConfig.filtered_episodes = 1.5 is invalid: must "
                               "be a fraction in \\[0, 1\\]"),
    ("filtered_episodes", True, "EnvConfig.filtered_episodes"),
])
def test_env_config_validation_messages(field, value, match):
    with pytest.raises(ValueError, match=match):
        EnvConfig(**{field: value})


def test_hanging_starts_only_for_the_swing_up_task():
    assert TrainConfig(task="swingup", env=dict(hanging_starts=0.2))
    with pytest.raises(ValueError, match="TrainConfig.env.hanging_starts = 0.2 is "
                                         "invalid: must be 0 for the balance task"):
        TrainConfig(task="balance", env=dict(hanging_starts=0.2))


def test_a_missing_balancer_is_refused_where_its_path_is_read(tmp_path):
    from jaxpole.rl import cli

    with pytest.raises(ValueError, match="balancer '/nonexistent/balance' is "
                                         "invalid: no exported actor there"):
        cli.main(["--out", str(tmp_path / "run"), "--balancer",
                  "/nonexistent/balance"])
    assert not (tmp_path / "run").exists()  # refused before anything is written
    with pytest.raises(ValueError, match="env.handover = 'b' is not a config field"):
        TrainConfig.from_dict({"env": {"handover": "b"}})  # a balancer is a value


def test_unknown_fields_are_refused_with_the_known_ones_listed(tmp_path):
    with pytest.raises(ValueError, match=r"unknown TrainConfig field\(s\) \['bogus'\]"):
        TrainConfig.from_dict({"bogus": 1})
    with pytest.raises(ValueError, match=r"\['env.bogus'\]"):
        TrainConfig.from_dict({"env": {"bogus": 1}})
    bad = tmp_path / "bad.json"
    bad.write_text("{num_envs: 8")
    with pytest.raises(ValueError, match="bad.json.*not valid JSON"):
        TrainConfig.load(str(bad))


def test_round_trip_and_paper_config():
    cfg = TrainConfig(num_envs=8, env=EnvConfig(obs_history=3,
                                                sensor_noise_std=[0, 0.01, 0, 0.05],
                                                start={"theta": [-1.0, 1.0]}))
    back = TrainConfig.from_dict(json.loads(cfg.to_json()))
    assert back == cfg and back.env.sensor_noise_std == (0, 0.01, 0, 0.05)
    from_array = EnvConfig(sensor_noise_std=np.array([0, 0.01, 0, 0.05]))
    assert from_array.sensor_noise_std == (0, 0.01, 0, 0.05)
    with pytest.raises(ValueError, match="EnvConfig.sensor_noise_std"):
        EnvConfig(sensor_noise_std=np.zeros((2, 2)))
    assert cfg.env.start_ranges == {"theta": (-1.0, 1.0)}
    p = paper_config("balance")
    assert (p.task, p.gamma, p.tau, p.batch_size, p.buffer_size) == (
        "balance", 0.95, 1e-3, 128, 1_000_000)
    assert p.env.noise_variance == 0.01 and not p.twin_critic
    assert cfg.replace(env={"obs_history": 2}).env.obs_history == 2


def test_static_key_ignores_rates_and_length_but_not_shapes():
    a = TrainConfig()
    assert a.static_key() == a.replace(gamma=0.9, actor_lr=1e-3, iterations=400,
                                       target_noise=0.1,
                                       actor_cooldown=0.25).static_key()
    assert a.static_key() != a.replace(num_envs=64).static_key()
    assert a.static_key() != a.replace(env={"obs_history": 2}).static_key()
    noisy = a.replace(env={"sensor_noise_std": (0, 0.01, 0, 0.05)})
    assert a.static_key() != noisy.static_key()  # the wrapper's constants
    assert a.static_key() != a.replace(mirror=True).static_key()


def test_flat_dict_names_env_fields_as_set_does():
    c = paper_config("balance").replace(gamma=0.9, env=dict(obs_history=2))
    flat = c.flat_dict()
    assert flat["gamma"] == 0.9 and flat["env.obs_history"] == 2
    assert "env" not in flat
    assert set(flat) == ({k for k in c.to_dict() if k != "env"}
                         | {f"env.{k}" for k in c.env.to_dict()})
