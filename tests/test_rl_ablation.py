"""`eval/rl_ablation.py`: every row sets a real departure of the short budget's
swing-up agent back to Table 2's value, and bad rows are refused before training."""

import importlib.util
import os

import pytest

from jaxpole.rl.config import paper_config
from jaxpole.rl.pair import pair_configs

_PATH = os.path.join(os.path.dirname(__file__), "..", "eval", "rl_ablation.py")
_spec = importlib.util.spec_from_file_location("rl_ablation", _PATH)
ablation = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(ablation)


def _flat(config):
    d = config.to_dict()
    return {**{k: v for k, v in d.items() if k != "env"},
            **{f"env.{k}": v for k, v in d["env"].items()}}


@pytest.mark.parametrize("row", [r for r in ablation.ROWS if r != "recipe"])
def test_each_row_is_one_departure_set_back_to_table2(row):
    recipe = pair_configs("short")["swingup"]
    changed = _flat(recipe.replace(**ablation.ROWS[row]))
    paper, before = _flat(paper_config("swingup")), _flat(recipe)
    moved = {k for k in changed if changed[k] != before[k]}
    assert len(moved) == 1  # one field
    (field,) = moved
    assert changed[field] == paper[field] != before[field]  # Table 2's value


def test_the_table_and_the_refusals(capsys):
    results = [dict(row="recipe", seed=s, lab=x, paper_ekf=y)
               for s, x, y in ((0, 0.9, 0.8), (1, 1.0, 0.6))]
    out = ablation.table(results)
    assert "| recipe | `{}` | 90.0 % | 100.0 % | 95.0 % | 70.0 % |" in out
    for bad in (["--rows", "nope"], ["--n", "0"]):
        with pytest.raises(SystemExit) as err:
            ablation.main(bad)
        assert err.value.code == 2
    assert "unknown: choose among" in capsys.readouterr().err
