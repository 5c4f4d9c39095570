"""The public API is pinned: a change to it must change this list on purpose."""

import subprocess
import sys

import jaxpole

PUBLIC = [
    "CartPoleParams",
    "Controller",
    "EpisodeMetrics",
    "FAILURE_NAMES",
    "ParamRanges",
    "Realism",
    "Rollout",
    "TrainConfig",
    "controllers",
    "derivative",
    "distributed",
    "dynamics",
    "env",
    "evaluate",
    "evaluate_pair",
    "experiments",
    "identify_friction",
    "identify_inertial",
    "integrate",
    "is_valid",
    "lab_sensing",
    "load_policy",
    "lqr_gain",
    "make",
    "make_filtered",
    "make_model_based",
    "make_switching",
    "make_train",
    "model_based_from_params",
    "nominal",
    "paper_sensor_noise",
    "parallel",
    "params",
    "plant",
    "plant_from_xi",
    "pseudo_energy",
    "rl",
    "sample_params",
    "simulate",
    "simulate_batch",
    "stack_params",
    "step",
    "summarize",
    "sysid",
    "table3_ranges",
    "total_energy",
    "train_pair",
    "wrap_angle",
    "xi",
]


def test_public_api_is_pinned():
    assert sorted(jaxpole.__all__) == sorted(PUBLIC)


def test_every_public_name_resolves():
    for name in PUBLIC:
        assert getattr(jaxpole, name) is not None, name
    assert "lqr_gain" in dir(jaxpole)


def test_unknown_attribute_is_a_clear_error():
    try:
        jaxpole.no_such_thing  # noqa: B018
    except AttributeError as err:
        assert "no_such_thing" in str(err)
    else:
        raise AssertionError("expected AttributeError")


def test_import_is_light():
    # the RL stack (optax, orbax) loads only when asked for
    code = (
        "import sys, jaxpole; "
        "print(int(any(m.startswith(('orbax', 'optax')) "
        "for m in sys.modules)))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True
    )
    assert out.stdout.strip() == "0"


def test_cli_lists_its_commands():
    out = subprocess.run(
        [sys.executable, "-m", "jaxpole", "--help"],
        capture_output=True,
        text=True,
        check=True,
    )
    for command in ("identify", "evaluate", "train", "study"):
        assert command in out.stdout


def test_the_pair_script_runs_without_a_double_import_warning():
    # `python -m jaxpole.rl.pair_cli` is the shipped pair's command; jaxpole.rl imports
    # it lazily, so runpy does not warn that the module was already imported
    out = subprocess.run(
        [sys.executable, "-W", "error::RuntimeWarning", "-m", "jaxpole.rl.pair_cli",
         "--help"],
        capture_output=True,
        text=True,
    )
    assert out.returncode == 0, out.stderr
    assert "RuntimeWarning" not in out.stderr
    import jaxpole.rl as rl

    assert rl.train_pair is jaxpole.train_pair and callable(rl.pair_configs)
