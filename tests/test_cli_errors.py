"""Regression tests of issue 19's CLI defects: every misuse is refused before any
work with ONE line on stderr naming the option, the value and what is allowed, exit
status 2 and no traceback (``--debug`` shows one). In-process through
`jaxpole.cli.main`, except two subprocess runs of the real entry point."""

import json
import os
import subprocess
import sys
import types

import pytest

from jaxpole import cli
from jaxpole.cli import main


def _refused(capsys, argv, *needles, command=None):
    """Run ``jaxpole argv``: rc 2, exactly one stderr line, naming ``needles``."""
    try:
        rc = main(argv)
    except SystemExit as exc:  # argparse's own errors exit
        rc = exc.code
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert rc == 2, err
    assert len(lines) == 1, err
    assert "Traceback" not in err
    prefix = "jaxpole" if command == "" else f"jaxpole {command or argv[0]}"
    assert lines[0].startswith(f"{prefix}: error: "), lines[0]
    for needle in needles:
        assert needle in lines[0], (needle, lines[0])
    assert "compiling" not in err  # refused before any work
    return lines[0]


# -- evaluate -----------------------------------------------------------------------


@pytest.mark.parametrize(
    "argv, needles",
    [
        (["--n", "0"], ["--n", "0", ">= 1"]),
        (["--n", "many"], ["--n", "'many'", "not an integer"]),
        (["--n", "3000000000"], ["--n 3000000000", "memory", "available",
                                 "allowed: --n <="]),
        (["--seed", "99999999999999999999"], ["--seed", "[0, 4294967295]"]),
        (["--key", "-1"], ["--key", "-1", "[0, 4294967295]"]),
        (["--f-max", "nan"], ["--f-max", "nan", "finite"]),
        (["--f-max", "0"], ["--f-max", "0", "(0.0, 6.0]"]),
        (["--f-max", "7"], ["--f-max", "7", "(0.0, 6.0]"]),
        (["--duration", "inf"], ["--duration", "inf", "finite"]),
        (["--duration", "4"], ["--duration 4.0", ">= 5.0 s"]),
        (["--duration", "5.005"], ["--duration 5.005", "whole number"]),
        (["--filter"], ["--filter needs --noise"]),
        (["--build", "oracle"], ["--build", "'oracle'", "exact", "nominal"]),
        (["--policy", "/nonexistent/pair"], ["--policy", "/nonexistent/pair",
                                             "shipped"]),
        (["--policy", "shipped", "--build", "nominal"], ["--build", "--policy"]),
        (["--policy", "shipped", "--f-max", "3"], ["--f-max", "--policy"]),
    ],
)
def test_evaluate_misuse_is_one_line(capsys, argv, needles):
    _refused(capsys, ["evaluate", *argv], *needles)


def test_evaluate_json_to_a_directory_or_unwritable_path_is_refused_up_front(
        capsys, tmp_path):
    _refused(capsys, ["evaluate", "--json", str(tmp_path)], "--json",
             "is a directory")
    blocker = tmp_path / "a_file"
    blocker.write_text("x")
    _refused(capsys, ["evaluate", "--json", str(blocker / "out.json")], "--json",
             "not a directory")
    # /proc refuses new files even to root: the probe finds it, not os.access
    _refused(capsys, ["evaluate", "--json", "/proc/jaxpole-summary.json"], "--json",
             "cannot write")
    assert os.listdir(tmp_path) == ["a_file"]  # the probes left nothing behind


def test_policy_that_cannot_be_loaded_names_the_option(capsys, tmp_path):
    bad = tmp_path / "pair"
    bad.mkdir()
    (bad / "swingup.json").write_text("{}")
    _refused(capsys, ["evaluate", "--policy", str(bad), "--n", "2"], "--policy",
             str(bad), "cannot be loaded")


# -- study --------------------------------------------------------------------------


def test_study_misuse_is_one_line(capsys, tmp_path):
    # the real pushes are never silently dropped: a wrong folder is refused
    _refused(capsys, ["study", "--data-dir", "/nonexistent"], "--data-dir",
             "/nonexistent", "no such directory", "complexpendulum")
    _refused(capsys, ["study", "--data-dir", str(tmp_path)], "--data-dir",
             "no complexpendulum/")
    (tmp_path / "complexpendulum").mkdir()
    _refused(capsys, ["study", "--data-dir", str(tmp_path)], "lacks params.xml")
    # free swings alone are not pushes
    (tmp_path / "complexpendulum" / "params.xml").write_text("<x/>")
    (tmp_path / "complexpendulum" / "FreeFall1.csv").write_text("t\n0\n")
    _refused(capsys, ["study", "--data-dir", str(tmp_path)], "Beschl*.csv")
    out = tmp_path / "report_file"
    out.write_text("x")
    _refused(capsys, ["study", "--out", str(out)], "--out", "is a file")
    _refused(capsys, ["study", "--out", "/proc/jaxpole-report"], "--out",
             "cannot write")
    _refused(capsys, ["study", "--trials", "3"], "--trials", "3", "even")
    _refused(capsys, ["study", "--population", "0"], "--population", "even int >= 2")
    _refused(capsys, ["study", "--population", "1000000000"], "--population",
             "memory")
    _refused(capsys, ["study", "--seed", str(2**64)], "--seed", "[0, 4294967295]")
    _refused(capsys, ["study", "--budget", "huge"], "--budget", "'huge'")


# -- the common mechanism, for every sub-command ---------------------------------------


@pytest.fixture
def fake_command(monkeypatch):
    """A sub-command ``fake`` whose body raises what the test asks for."""
    module = types.ModuleType("jaxpole_fake_cli")
    state = {}

    def register(sub):
        p = sub.add_parser("fake")
        p.add_argument("--config")
        p.add_argument("--seed", type=int, default=0)
        p.set_defaults(func=lambda args: state["body"](args))

    module.register = register
    monkeypatch.setitem(sys.modules, "jaxpole_fake_cli", module)
    monkeypatch.setitem(cli._COMMANDS, "fake", "jaxpole_fake_cli")
    return state


def test_user_errors_of_any_subcommand_are_one_line(capsys, fake_command, tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")

    def load(args):
        with open(args.config) as fh:
            return json.load(fh)

    fake_command["body"] = load
    # a JSONDecodeError names the file
    _refused(capsys, ["fake", "--config", str(bad)], str(bad), "invalid JSON",
             "line 1 column 2")
    # a missing file is named
    _refused(capsys, ["fake", "--config", str(tmp_path / "none.json")],
             "No such file or directory", "none.json")

    def overflow(args):
        raise OverflowError("Python int too large to convert to C long")

    fake_command["body"] = overflow
    _refused(capsys, ["fake"], "too large", "--seed")

    def multi_line(args):
        raise ValueError("first part\n  second part")

    fake_command["body"] = multi_line
    assert _refused(capsys, ["fake"]).endswith("first part second part")
    # every sub-command's seeds are checked before it runs (2**32 would wrap to 0)
    fake_command["body"] = lambda args: pytest.fail("ran with a bad seed")
    _refused(capsys, ["fake", "--seed", str(2**32)], "--seed 4294967296",
             "[0, 4294967295]")


def test_debug_shows_the_traceback_and_bugs_keep_theirs(capsys, fake_command):
    def bad_value(args):
        raise ValueError("--thing 3 is not allowed")

    fake_command["body"] = bad_value
    assert main(["fake", "--debug"]) == 2
    err = capsys.readouterr().err
    assert "Traceback" in err and err.strip().endswith(
        "jaxpole fake: error: --thing 3 is not allowed")

    def bug(args):
        raise RuntimeError("a bug, not a user error")

    fake_command["body"] = bug
    with pytest.raises(RuntimeError, match="a bug"):
        main(["fake"])


def test_train_user_errors_go_through_the_handler(capsys, tmp_path):
    # the trainer's parser is another module; the top-level handler wraps it
    _refused(capsys, ["train", "--out", str(tmp_path / "r"), "--seed", str(2**40)],
             "--seed", "[0, 4294967295]")
    bad = tmp_path / "cfg.json"
    bad.write_text("{oops")
    _refused(capsys, ["train", "--out", str(tmp_path / "r"), "--config", str(bad)],
             str(bad))


def test_argparse_errors_are_one_line(capsys):
    _refused(capsys, ["evaluate", "--bogus"], "unrecognized arguments: --bogus",
             command="")
    _refused(capsys, ["nosuchcommand"], "invalid choice", command="")


def test_version(capsys):
    from jaxpole import __version__

    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0
    assert capsys.readouterr().out.strip() == f"jaxpole {__version__}"


def test_the_real_entry_point_refuses_a_huge_batch_at_once():
    # issue 19: killed for memory after 133 s with no message; now refused at once
    proc = subprocess.run(
        [sys.executable, "-m", "jaxpole", "evaluate", "--n", "3000000000"],
        capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    lines = [ln for ln in proc.stderr.splitlines()
             if ln.strip() and not ln.startswith("WARNING")]
    assert len(lines) == 1 and "memory" in lines[0] and "--n 3000000000" in lines[0]


_UNRUN_WRITE = """
import sys
from jaxpole.cli import run_reporting

async def write_fragment():  # a storage write, as a failed orbax save leaves one
    pass

pending = []

def call():
    pending.append(write_fragment())  # created, never run
    raise ValueError("the disk is full")

sys.exit(run_reporting("prog", call, debug={debug}))
"""


@pytest.mark.parametrize("debug", [False, True])
def test_a_write_left_unrun_by_a_failed_save_adds_no_line(debug):
    r = subprocess.run([sys.executable, "-c", _UNRUN_WRITE.format(debug=debug)],
                       capture_output=True, text=True)
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert r.returncode == 2
    assert "prog: error: the disk is full" in lines
    if debug:  # --debug keeps everything: the traceback and the warning
        assert "Traceback" in r.stderr and "never awaited" in r.stderr
    else:
        assert lines == ["prog: error: the disk is full"], r.stderr
