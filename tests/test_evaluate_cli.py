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
