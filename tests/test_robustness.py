import jax
import numpy as np
import pytest

from jaxpole.controllers import model_based_from_params
from jaxpole.evaluate import evaluate, wilson_interval
from jaxpole.experiments import robustness
from jaxpole.experiments.robustness import MapAxes
from jaxpole.params import CartPoleParams, nominal, stack_params, table3_ranges

AXES = MapAxes("pole_com", (0.16, 0.22, 0.28), "coulomb_friction", (1.0, 2.5))
TRIALS = 2
DURATION = 20.0  # [s] the study's episodes


def test_grid_plants_match_plants_built_one_by_one():
    plants = robustness.grid_plants(AXES, TRIALS)
    ny, nx = AXES.shape
    assert (ny, nx) == (2, 3) and plants.batch_shape == (ny * nx * TRIALS,)
    # the reference: each cell's plant built by hand, the uniform pole's J of its l
    by_hand = [CartPoleParams(pole_com=x, coulomb_friction=y)
               for y in AXES.y_values for x in AXES.x_values for _ in range(TRIALS)]
    ref = stack_params(by_hand)
    for name, value in plants.asdict().items():
        np.testing.assert_allclose(value, getattr(ref, name), rtol=1e-6, err_msg=name)
    # episode 9 is cell (1, 1): l = 0.22, F_c = 2.5, J = m l^2 / 3
    assert float(plants.pole_com[9]) == pytest.approx(0.22)
    assert float(plants.coulomb_friction[9]) == pytest.approx(2.5)
    assert float(plants.pole_inertia[9]) == pytest.approx(0.12 * 0.22**2 / 3)


def test_grid_plants_keep_the_bases_other_fields_and_inertia():
    base = CartPoleParams(pole_inertia=0.003, gravity=9.8)
    axes = MapAxes("cart_mass", (0.8, 1.2), "viscous_friction", (3.0, 5.0))
    plants = robustness.grid_plants(axes, 1, base)
    np.testing.assert_allclose(plants.cart_mass, [0.8, 1.2, 0.8, 1.2])
    np.testing.assert_allclose(plants.viscous_friction, [3.0, 3.0, 5.0, 5.0])
    np.testing.assert_allclose(plants.pole_inertia, 0.003)  # m, l unchanged: J kept
    np.testing.assert_allclose(plants.gravity, 9.8)


def test_success_grid_counts_each_cells_trials():
    success = np.zeros(12, bool)
    success[[0, 1, 3, 10]] = True  # cell (0,0) twice, (0,1) once, (1,2) once
    np.testing.assert_array_equal(robustness.success_grid(success, AXES, TRIALS),
                                  [[2, 1, 0], [0, 0, 1]])
    with pytest.raises(ValueError, match="shape"):
        robustness.success_grid(success[:10], AXES, TRIALS)


def test_default_maps_span_table3_and_beyond():
    maps = robustness.default_maps(5, 4)
    assert [m.name for m in maps] == ["pole_com-coulomb_friction",
                                      "cart_mass-viscous_friction"]
    bounds = table3_ranges().bounds
    for m in maps:
        assert m.shape == (4, 5)
        for field, values in ((m.x, m.x_values), (m.y, m.y_values)):
            lo, hi = (float(v) for v in bounds[field])
            assert values[0] < lo and values[-1] > hi  # beyond Table 3 both ways
            assert (values[0], values[-1]) == pytest.approx(
                robustness.DEFAULT_SPANS[field])


@pytest.mark.parametrize("kwargs, match", [
    (dict(x="gravity"), "allowed"),
    (dict(x_values=()), "non-empty"),
    (dict(y_values=(2.0, 1.0)), "increasing"),
    (dict(x_values=(0.2, float("nan"))), "finite"),
    (dict(y="pole_com"), "differ"),
])
def test_map_axes_refuse_bad_grids(kwargs, match):
    fields = dict(x="pole_com", x_values=(0.2, 0.25), y="coulomb_friction",
                  y_values=(1.0, 2.0))
    with pytest.raises(ValueError, match=match):
        MapAxes(**{**fields, **kwargs})


def test_bad_trials_and_sizes_are_refused():
    with pytest.raises(ValueError, match="trials"):
        robustness.grid_plants(AXES, 0)
    with pytest.raises(ValueError, match="nx"):
        robustness.default_maps(1, 3)
    with pytest.raises(ValueError, match="one plant"):
        robustness.grid_plants(AXES, 1, CartPoleParams().broadcast(2))


@pytest.fixture(scope="module")
def nominal_map():
    ctrl = model_based_from_params(nominal())
    key = jax.random.key(3)
    out = robustness.robustness_map(ctrl, AXES, key, trials=TRIALS,
                                    duration=DURATION, shard=False)
    return ctrl, key, out


def test_map_cells_equal_a_direct_evaluation_of_the_same_plants(nominal_map):
    ctrl, key, out = nominal_map
    # the same plants, built by hand, the same start states and key, scored directly
    plants = stack_params([CartPoleParams(pole_com=x, coulomb_friction=y)
                           for y in AXES.y_values for x in AXES.x_values
                           for _ in range(TRIALS)])
    states0 = robustness.grid_trials(AXES, TRIALS, key).states0
    trials_key = robustness.grid_trials(AXES, TRIALS, key).key
    direct = np.asarray(evaluate(ctrl, plants, trials_key, states0=states0,
                                 duration=DURATION).success)
    counts = np.zeros(AXES.shape, int)
    for b, ok in enumerate(direct):
        i, j = divmod(b // TRIALS, len(AXES.x_values))
        counts[i, j] += int(ok)
    assert out["successes"] == counts.tolist()
    # the nominal controller succeeds on its own plant and fails somewhere else
    assert 0 < counts.sum() < direct.size
    assert out["success_rate"] == (counts / TRIALS).tolist()
    assert out["overall"]["successes"] == counts.sum()
    for i in range(2):
        for j in range(3):
            lo, hi = wilson_interval(int(counts[i, j]), TRIALS)
            assert (out["ci95_low"][i][j], out["ci95_high"][i][j]) == (lo, hi)


def test_map_is_deterministic_and_plain_python(nominal_map):
    import json

    ctrl, key, out = nominal_map
    again = robustness.robustness_map(ctrl, AXES, key, trials=TRIALS,
                                      duration=DURATION, shard=False)
    assert again == out
    json.dumps(out, allow_nan=False)  # plain numbers for results.json


def test_map_figure_is_written(tmp_path, nominal_map):
    from jaxpole.experiments import figures

    _, _, out = nominal_map
    path = figures.robustness_maps(
        {"model_based": out, "copy": out}, str(tmp_path / "map.png"),
        spans={f: robustness.table3_span(f) for f in (AXES.x, AXES.y)},
        models={"model_based": {"pole_com": 0.22, "coulomb_friction": 2.04}})
    assert (tmp_path / "map.png").stat().st_size > 10_000 and path.endswith("map.png")
