"""The independent NumPy plant (`jaxpole.testing.numpy_plant`) against hand
calculations and against itself (its two formulations of Eq. (4)); its comparisons
with jaxpole are in test_dynamics.py, test_integrate.py and test_simulate.py."""

import ast
import inspect

import numpy as np
import pytest

from jaxpole.params import CartPoleParams
from jaxpole.plant import LAB_NOISE_STD, LAB_QUANTISATION
from jaxpole.testing import numpy_plant as npl

NOMINAL = {k: float(v) for k, v in CartPoleParams().asdict().items()}


def _batch(p, n):
    return {k: np.full(n, v) for k, v in p.items()}


def test_imports_nothing_but_numpy():
    tree = ast.parse(inspect.getsource(npl))
    names = {a.name.split(".")[0] for node in ast.walk(tree)
             if isinstance(node, ast.Import) for a in node.names}
    names |= {node.module.split(".")[0] for node in ast.walk(tree)
              if isinstance(node, ast.ImportFrom) and node.module}
    assert names <= {"numpy", "__future__"}


def test_massless_pole_is_a_pushed_cart_by_hand():
    # m = 0: x_dd = (F - k v - F_c tanh(v / 0.01)) / M; the pole's own equation then
    # reads J th_dd = 0. Hand numbers: M = 2, F = 3, k = 0.5, F_c = 0.4, v = 0.02:
    # x_dd = (3 - 0.01 - 0.4 tanh(2)) / 2
    p = dict(NOMINAL, pole_mass=0.0, cart_mass=2.0, viscous_friction=0.5,
             coulomb_friction=0.4)
    want = (3 - 0.01 - 0.4 * np.tanh(2.0)) / 2
    d = npl.derivative(p, [0.0, 0.02, 0.3, 0.0], 3.0, "smooth")
    np.testing.assert_allclose(d, [0.02, want, 0.0, 0.0], rtol=1e-14, atol=1e-15)
    db = npl.derivative_batch(_batch(p, 1), np.array([[0.0, 0.02, 0.3, 0.0]]), 3.0)
    np.testing.assert_allclose(db[0], d, rtol=1e-14, atol=1e-15)


def test_rk4_is_exact_for_the_quadratic_path_of_a_frictionless_cart():
    # no pole mass, no friction, constant F: x = x0 + v0 t + F t^2 / (2 M), which
    # RK4 integrates without error
    p = dict(NOMINAL, pole_mass=0.0, viscous_friction=0.0, coulomb_friction=0.0)
    M, F, t = p["cart_mass"], 1.5, 0.2
    s = npl.rk4(p, [0.1, -0.3, 0.0, 0.0], F, t, "none", n=3)
    np.testing.assert_allclose(
        s, [0.1 - 0.3 * t + F * t * t / (2 * M), -0.3 + F * t / M, 0.0, 0.0],
        rtol=1e-13, atol=1e-15)


@pytest.mark.parametrize("friction", ["smooth", "exact"])
def test_closed_form_batch_equals_the_mass_matrix_solve(friction):
    rng = np.random.default_rng(0)
    n = 64
    s = np.column_stack([rng.uniform(-0.2, 0.2, n), rng.uniform(-1, 1, n),
                         rng.uniform(-np.pi, np.pi, n), rng.uniform(-5, 5, n)])
    s[::4, 1] = 0.0  # carts at rest: stuck or breaking away (exact friction)
    force = rng.uniform(-6, 6, n)
    p = _batch(NOMINAL, n)
    direction = npl.coulomb_direction(p, s, force) if friction == "exact" else None
    got = npl.derivative_batch(p, s, force, direction)
    want = np.stack([npl.derivative(NOMINAL, s[i], force[i], friction)
                     for i in range(n)])
    if friction == "exact":
        # at rest, the single-state law decides stick or slip by itself; the batch
        # took the same decision through the frozen direction
        assert (direction[::4] == 0).any() and (direction[::4] != 0).any()
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)


def test_exact_friction_step_stops_the_cart_where_it_would_reverse():
    # a cart sliding slowly against strong friction, no pole mass: the step would
    # carry the velocity through zero, so it ends at rest
    p = _batch(dict(NOMINAL, pole_mass=0.0, coulomb_friction=5.0), 1)
    s = np.array([[0.0, 0.01, 0.0, 0.0]])
    new = npl.rk4_batch(p, s, np.zeros(1), 0.01, "exact")
    assert new[0, 1] == 0.0 and 0.0 < new[0, 0] < 0.01 * 0.01


def test_observation_side_by_hand():
    s = np.array([[0.1, -0.2, np.pi / 2, 3.0]])
    np.testing.assert_allclose(npl.features(s), [[0.1, -0.2, 1.0, 0.0, 3.0]],
                               atol=1e-15)
    np.testing.assert_allclose(npl.wrap(np.array([3 * np.pi / 2, -0.5])),
                               [-np.pi / 2, -0.5])
    # the lab rig's sensors as jaxpole describes them
    np.testing.assert_array_equal(npl.LAB_QUANTISATION, LAB_QUANTISATION)
    np.testing.assert_array_equal(npl.LAB_NOISE_STD, LAB_NOISE_STD)
    y = npl.measure_lab(np.tile([[0.01, 0.0, 0.002, 0.0]], (20000, 1)),
                        np.random.default_rng(1))
    q = LAB_QUANTISATION
    # quantised first: 0.01 m -> 174 steps, 0.002 rad -> 1 step; then the noise
    err = np.abs(y.mean(0) - [174 * q[0], 0.0, q[2], 0.0])
    assert np.all(err < 4 * np.asarray(LAB_NOISE_STD) / np.sqrt(20000))
    np.testing.assert_allclose(y.std(0), LAB_NOISE_STD, rtol=0.03)
