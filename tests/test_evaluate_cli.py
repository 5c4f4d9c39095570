"""The ``jaxpole evaluate`` sub-command."""

import argparse
import json

import pytest

from jaxpole import evaluate_cli


def _parser():
    parser = argparse.ArgumentParser(prog="jaxpole")
    evaluate_cli.register(parser.add_subparsers(dest="command"))
    return parser


def test_cli_runs_and_writes_json(tmp_path, capsys):
    out = tmp_path / "summary.json"
    args = _parser().parse_args(["evaluate", "--n", "2", "--duration", "5",
                                 "--build", "nominal", "--json", str(out)])
    assert args.func(args) == 0
    summary = json.loads(out.read_text())
    assert summary["n"] == 2 and summary["build"] == "nominal"
    assert sum(summary["failure_counts"].values()) == 2
    assert 0.0 <= summary["success_rate"] <= 1.0
    assert json.loads(capsys.readouterr().out)["n"] == 2


def test_cli_rejects_bad_choice():
    with pytest.raises(SystemExit):
        _parser().parse_args(["evaluate", "--build", "true-plant"])


def test_run_model_based_bad_build():
    import jax

    from jaxpole.params import sample_params

    with pytest.raises(ValueError, match="build"):
        evaluate_cli.run_model_based(sample_params(jax.random.PRNGKey(0), n=2),
                                     build="oracle")


def test_filter_needs_noise():
    import jax

    from jaxpole.params import sample_params

    with pytest.raises(ValueError, match="nothing to filter"):
        evaluate_cli.run_model_based(sample_params(jax.random.PRNGKey(0), n=2),
                                     filtered=True)


def test_cli_filter_keeps_the_exact_model_based_controller_up_under_paper_noise(
        tmp_path):
    # Raw paper noise (std 0.1 on every state) defeats the controller; the EKF on
    # its own (exact) model restores most of it. Measured on these 16 plants: 0 / 16
    # and 12 / 16 (0.89 on 200 plants of another seed).
    results = {}
    for flag in ([], ["--filter"]):
        out = tmp_path / f"s{len(flag)}.json"
        args = _parser().parse_args(["evaluate", "--n", "16", "--noise", *flag,
                                     "--json", str(out)])
        assert args.func(args) == 0
        results[bool(flag)] = json.loads(out.read_text())
    assert results[True]["filtered"] and not results[False]["filtered"]
    assert results[False]["success_rate"] <= 0.1
    assert results[True]["success_rate"] >= 0.6
