"""The ``jaxpole evaluate`` sub-command (run in-process through `jaxpole.cli.main`)."""

import json
import shutil

import jax
import numpy as np
import pytest

from jaxpole import evaluate_cli
from jaxpole.cli import main


def _strict(text):
    def refuse(token):
        raise ValueError(f"invalid JSON token {token}")

    return json.loads(text, parse_constant=refuse)


def test_cli_runs_prints_a_table_and_writes_strict_json(tmp_path, capsys):
    out = tmp_path / "sub" / "summary.json"  # a missing folder is created
    rc = main(["evaluate", "--n", "2", "--duration", "5", "--build", "nominal",
               "--json", str(out)])
    assert rc == 0
    summary = _strict(out.read_text())  # NaN / inf written as null
    assert summary["n"] == 2 and summary["build"] == "nominal"
    assert sum(summary["failure_counts"].values()) == 2
    assert 0.0 <= summary["success_rate"] <= 1.0
    assert set(summary["failure_counts"]) >= {"invalid_plant", "rail_hit"}
    # 5 s from hanging: never upright, so the time statistics are null
    assert summary["time_to_upright"]["p50"] is None
    lo, hi = summary["success_ci95"]
    assert 0.0 <= lo <= summary["success_rate"] <= hi <= 1.0
    captured = capsys.readouterr()
    for row in ("success", "95 % CI", "failure code", "never_upright",
                "time to upright", "max |x|"):
        assert row in captured.out
    assert "compiling 2 episodes" in captured.err and " s; running" in captured.err
    # the numbers are the library's for the same plants (--seed 42) and key (--key 0)
    from jaxpole.controllers import model_based_from_params
    from jaxpole.evaluate import evaluate, summarize
    from jaxpole.params import CartPoleParams, sample_params

    plants = sample_params(jax.random.PRNGKey(42), n=2)
    want = summarize(evaluate(model_based_from_params(CartPoleParams()), plants,
                              jax.random.PRNGKey(0), duration=5.0, shard=True,
                              substeps=10))  # the plant at 1 ms (SCORING_STEP)
    assert summary["failure_counts"] == want["failure_counts"]
    assert summary["max_abs_x"]["max"] == pytest.approx(want["max_abs_x"]["max"])
    assert summary["effort"]["mean"] == pytest.approx(want["effort"]["mean"])


def test_run_model_based_bad_build():
    from jaxpole.params import sample_params

    with pytest.raises(ValueError, match="build"):
        evaluate_cli.run_model_based(sample_params(jax.random.PRNGKey(0), n=2),
                                     build="oracle")


def test_filter_needs_noise():
    from jaxpole.params import sample_params

    with pytest.raises(ValueError, match="nothing to filter"):
        evaluate_cli.run_model_based(sample_params(jax.random.PRNGKey(0), n=2),
                                     filtered=True)


def test_json_safe_replaces_non_finite_values():
    value = {"a": float("nan"), "b": [1.0, float("inf"), {"c": -float("inf")}], "d": 2}
    assert evaluate_cli.json_safe(value) == {"a": None, "b": [1.0, None, {"c": None}],
                                             "d": 2}


def test_policy_shipped_and_a_trained_directory_score_alike(tmp_path, capsys):
    # a trained pair is a directory of swingup.* and balance.* (as rl.pair writes);
    # the shipped one copied there must score bit for bit as --policy shipped
    from jaxpole.rl.policy import SHIPPED

    pair = tmp_path / "pair"
    pair.mkdir()
    for name in ("swingup.npz", "swingup.json", "balance.npz", "balance.json"):
        shutil.copy(f"{SHIPPED}/{name}", pair / name)
    results = {}
    for policy in ("shipped", str(pair)):
        assert main(["evaluate", "--policy", policy, "--n", "2", "--duration", "5",
                     "--seed", "3", "--json", "-"]) == 0
        results[policy] = _strict(capsys.readouterr().out)
    a, b = results.values()
    assert a["controller"] == "policy shipped" and "build" not in a
    for field in ("failure_counts", "max_abs_x", "time_to_upright", "effort"):
        assert a[field] == b[field]


@pytest.mark.slow
def test_cli_filter_keeps_the_exact_model_based_controller_up_under_paper_noise(
        tmp_path):
    # Raw paper noise (std 0.1 on every state) defeats the controller; the EKF on
    # its own (exact) model restores most of it. Measured on these 16 plants: 0 / 16
    # and 12 / 16 (0.89 on 200 plants of another seed).
    results = {}
    for flag in ([], ["--filter"]):
        out = tmp_path / f"s{len(flag)}.json"
        assert main(["evaluate", "--n", "16", "--noise", *flag,
                     "--json", str(out)]) == 0
        results[bool(flag)] = json.loads(out.read_text())
    assert results[True]["filtered"] and not results[False]["filtered"]
    assert results[False]["success_rate"] <= 0.1
    assert results[True]["success_rate"] >= 0.6


def test_policy_behind_the_filter_is_the_filtered_composite():
    from jaxpole.plant import paper_sensor_noise
    from jaxpole.rl import load_policy

    ctrl, realism = evaluate_cli.policy_controller("shipped", noise=True,
                                                   filtered=True)
    want = load_policy(sensors=paper_sensor_noise())
    assert jax.tree_util.tree_structure(ctrl) == jax.tree_util.tree_structure(want)
    assert realism is not None and float(realism.noise_std[0]) == pytest.approx(0.1)
    raw, _ = evaluate_cli.policy_controller("shipped", noise=True)
    assert ctrl.name.endswith("+ EKF") and not raw.name.endswith("+ EKF")
    with pytest.raises(ValueError, match="nothing to filter"):
        evaluate_cli.policy_controller("shipped", filtered=True)


@pytest.mark.slow
def test_policy_behind_the_filter_runs(capsys):
    assert main(["evaluate", "--policy", "shipped", "--noise", "--filter", "--n", "2",
                 "--duration", "5", "--json", "-"]) == 0
    got = _strict(capsys.readouterr().out)
    assert got["filtered"] and got["noise"] and got["n"] == 2
    assert np.isclose(sum(got["failure_counts"].values()), 2)


def test_policy_names_are_unambiguous_and_the_loaded_pair_is_reported(
        tmp_path, monkeypatch, capsys):
    # ./shipped beside the built-in pair: the bare name is refused as ambiguous;
    # builtin:shipped and ./shipped each load what they say, and both the stderr
    # line and the JSON name the folder and the actors' metadata
    from jaxpole.rl.policy import SHIPPED

    monkeypatch.chdir(tmp_path)
    (tmp_path / "shipped").mkdir()
    for name in ("swingup.npz", "balance.npz", "balance.json"):
        shutil.copy(f"{SHIPPED}/{name}", tmp_path / "shipped" / name)
    meta = json.loads(open(f"{SHIPPED}/swingup.json").read())
    meta["iteration"] = 123  # marks the copy
    (tmp_path / "shipped" / "swingup.json").write_text(json.dumps(meta))
    args = ["--n", "2", "--duration", "5", "--json", "-"]

    assert main(["evaluate", "--policy", "shipped", *args]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "ambiguous" in err[0]
    assert "builtin:shipped" in err[0] and "./shipped" in err[0]

    got = {}
    for policy in ("builtin:shipped", "./shipped"):
        assert main(["evaluate", "--policy", policy, *args]) == 0
        captured = capsys.readouterr()
        got[policy] = (_strict(captured.out), captured.err)
    (builtin, berr), (folder, ferr) = got.values()
    assert builtin["policy_loaded"]["builtin"] is True
    assert builtin["policy_loaded"]["path"] == str(__import__("os").path.abspath(
        SHIPPED))
    assert builtin["policy_loaded"]["swingup"]["iteration"] == 6000
    assert builtin["policy_loaded"]["swingup"]["task"] == "swingup"
    assert folder["policy_loaded"]["builtin"] is False
    assert folder["policy_loaded"]["path"] == str(tmp_path / "shipped")
    assert folder["policy_loaded"]["swingup"]["iteration"] == 123
    assert "the built-in pair in" in berr and "iteration 6000" in berr
    assert str(tmp_path / "shipped") in ferr and "iteration 123" in ferr
    # the same weights: the same scores
    assert builtin["failure_counts"] == folder["failure_counts"]
    assert main(["evaluate", "--policy", "builtin:other", *args]) == 2
    assert "no built-in pair 'other'" in capsys.readouterr().err
