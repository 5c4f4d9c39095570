"""`eval/rl_ablation.py`: every row sets a real departure of the short budget's
agents back to Table 2's value, and bad rows are refused before training."""

import importlib.util
import os

import pytest

from jaxpole.rl.config import paper_config
from jaxpole.rl.pair import pair_configs

_PATH = os.path.join(os.path.dirname(__file__), "..", "eval", "rl_ablation.py")
_spec = importlib.util.spec_from_file_location("rl_ablation", _PATH)
ablation = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(ablation)


@pytest.mark.parametrize("agent,row", [(a, r) for a, rows in ablation.AGENTS.items()
                                       for r in rows if r != "recipe"])
def test_each_row_is_one_departure_set_back_to_table2(agent, row):
    recipe = pair_configs("short")[agent]
    changed = recipe.replace(**ablation.AGENTS[agent][row]).flat_dict()
    paper, before = paper_config(agent).flat_dict(), recipe.flat_dict()
    moved = {k for k in changed if changed[k] != before[k]}
    assert len(moved) == (2 if row in ablation.COUPLED else 1)  # one field
    for field in moved:
        assert changed[field] == paper[field] != before[field]  # Table 2's value


def test_every_departure_of_each_agent_has_a_row():
    """The rows cover `report._departures`' list: every field where the short
    budget differs from Table 2 (the loop lengths aside, and the swing-up agent's
    1024 environments, ablated at 32 in the policies README)."""
    for agent, rows in ablation.AGENTS.items():
        config = pair_configs("short")[agent]
        recipe, paper = config.flat_dict(), paper_config(agent).flat_dict()
        departures = {k for k in recipe if recipe[k] != paper[k]} - {
            "iterations", "chunk_iterations"}
        covered = set()
        for change in rows.values():
            covered |= {k for k, v in config.replace(**change).flat_dict().items()
                        if v != recipe[k]}
        missing = departures - covered - ({"num_envs"} if agent == "swingup" else set())
        assert not missing, (agent, missing)


def test_the_table_and_the_refusals(capsys):
    results = [dict(row="recipe", seed=s, lab=x, paper_ekf=y)
               for s, x, y in ((0, 0.9, 0.8), (1, 1.0, 0.6))]
    out = ablation.table(results)
    assert "| recipe | `{}` | 90.0 % | 100.0 % | 95.0 % | 70.0 % |" in out
    for bad in (["--rows", "nope"], ["--n", "0"],
                ["--agent", "balance", "--rows", "hanging_start"]):
        with pytest.raises(SystemExit) as err:
            ablation.main(bad)
        assert err.value.code == 2
    err = capsys.readouterr().err
    assert "unknown for --agent swingup: choose among" in err
    assert "unknown for --agent balance: choose among" in err
