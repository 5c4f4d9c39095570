import pytest

from jaxpole.cli import main


def test_robustness_is_a_jaxpole_command(capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["robustness", "--help"])
    assert exit_.value.code == 0
    out = capsys.readouterr().out
    for option in ("--nx", "--ny", "--trials", "--policy", "--no-mpc", "--out"):
        assert option in out


@pytest.mark.parametrize("argv, needle", [
    (["--nx", "1"], "--nx: 1 is not allowed: must be an int >= 2"),
    (["--trials", "0"], "--trials: 0 is not allowed"),
    (["--seed", "-1"], "--seed"),
])
def test_bad_options_are_one_line_errors(argv, needle, capsys, tmp_path):
    with pytest.raises(SystemExit) as exit_:
        main(["robustness", "--out", str(tmp_path), *argv])
    assert exit_.value.code == 2
    err = capsys.readouterr().err
    assert needle in err and len(err.strip().splitlines()) == 1


def test_out_and_policy_are_checked_before_any_work(capsys, tmp_path):
    afile = tmp_path / "file"
    afile.write_text("")
    assert main(["robustness", "--out", str(afile)]) == 2
    assert "is a file" in capsys.readouterr().err
    assert main(["robustness", "--out", str(tmp_path / "o"),
                 "--policy", str(tmp_path / "none")]) == 2
    assert "--policy" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()
