"""`eval/rl_ablation.py`: its rows are the registry's departures, each set back to
Table 2's value, and bad rows are refused before training."""

import importlib.util
import os

import pytest

from jaxpole.rl import recipes

_PATH = os.path.join(os.path.dirname(__file__), "..", "eval", "rl_ablation.py")
_spec = importlib.util.spec_from_file_location("rl_ablation", _PATH)
ablation = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(ablation)


@pytest.mark.parametrize("agent", recipes.TASKS)
def test_the_rows_are_the_recipes_departures(agent):
    for name in recipes.RECIPES:
        rec = recipes.get(name)
        rows = ablation.rows_of(agent, name)
        assert rows == rec.ablation_rows(agent)
        own = {d.field for d in rec.departures.get(agent, ())}
        pair = {"pair." + d.field for d in rec.departures.get("pair", ())
                if agent == "swingup"}
        assert set(rows) == {"recipe"} | own | pair


def test_a_pair_row_goes_to_train_pair(tmp_path, monkeypatch):
    from jaxpole.rl import pair

    called = {}

    def fake(seed, out, **kw):
        called.update(kw)
        raise RuntimeError("stop")

    monkeypatch.setattr(pair, "train_pair", fake)
    with pytest.raises(RuntimeError):
        ablation.run_row("pair.handover", 0, str(tmp_path), 10)
    assert called["handover"] is False and called["configs"] == recipes.get().configs()
    called.clear()
    with pytest.raises(RuntimeError):
        ablation.run_row("gamma", 0, str(tmp_path), 10)
    assert called["configs"]["swingup"] == recipes.get().config("swingup").replace(
        gamma=0.95)
    assert "handover" not in called and called["recipe"] == recipes.DEFAULT


def test_the_table_and_the_refusals(capsys):
    results = [dict(row="recipe", seed=s, lab=x, paper_ekf=y)
               for s, x, y in ((0, 0.9, 0.8), (1, 1.0, 0.6))]
    out = ablation.table(results)
    assert "| recipe | `{}` | 90.0 % | 100.0 % | 95.0 % | 70.0 % |" in out
    for bad in (["--rows", "nope"], ["--n", "0"], ["--recipe", "full"],
                ["--agent", "balance", "--rows", "pair.handover"]):
        with pytest.raises(SystemExit) as err:
            ablation.main(bad)
        assert err.value.code == 2
    err = capsys.readouterr().err
    assert "unknown for --agent swingup: choose among" in err
    assert "unknown for --agent balance: choose among" in err
