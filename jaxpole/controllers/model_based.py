"""The paper's whole model-based controller (Sec. 3, Fig. 3) from identified quantities.

    force = F_ff( switch( swing-up Eq. (33),  LQR u = -K X ) )

* swing-up: energy pump on the pseudo-energy (Eq. 28) with log barriers (Eqs. 31-33);
* balance: LQR on Eq. (34) at the identified xi, Q = diag(20, 5, 100, 50), R = 1;
* switch: balance when ``abs(wrap(theta)) < 0.17`` rad (Remark 4);
* friction feed-forward (Fig. 2) around both, from the identified F_c and k.

`make_model_based` takes *identified* quantities; `model_based_from_params` builds it
from a plant's (or a batch of plants') exact parameters, for comparison."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jaxpole.controller import SWITCH_ANGLE, Controller
from jaxpole.controllers.friction import DEFAULT_V_REST, make_friction_compensation
from jaxpole.controllers.lqr import (
    _concrete,
    _weights,
    check_gravity,
    check_xi,
    lqr_gain,
    make_lqr,
)
from jaxpole.controllers.swing_up import (
    DEFAULT_K_V,
    DEFAULT_K_X,
    DEFAULT_V_MAX,
    DEFAULT_X_MAX,
    check_f_max,
    make_swing_up,
)
from jaxpole.controllers.switching import make_switching
from jaxpole.params import CartPoleParams
from jaxpole.params import xi as xi_of

DEFAULT_F_MAX = 2.0  # [N], chosen by eval/sweep_defaults.py (see eval/README.md)


def make_model_based(
    xi,
    coulomb,
    viscous,
    *,
    f_max=DEFAULT_F_MAX,
    gravity=9.81,
    Q=None,
    R=None,
    threshold=SWITCH_ANGLE,
    k_x=DEFAULT_K_X,
    x_max=DEFAULT_X_MAX,
    k_v=DEFAULT_K_V,
    v_max=DEFAULT_V_MAX,
    barriers: bool = True,
    barriers_always: bool = True,
    friction_compensation: bool = True,
    v_rest=DEFAULT_V_REST,
    u_rest=0.0,
    latch: bool = False,
    force_limit=None,
    solver: str | None = None,
    period: float | None = None,
) -> Controller:
    """Energy swing-up + LQR + switch + friction feed-forward from identified values.

    Args:
      xi: ``(3,)`` identified ``[M+m, ml, J+ml^2]`` [kg, kg m, kg m^2].
      coulomb, viscous: identified F_c [N] and k [N s/m] (Sec. 2.2).
      f_max: pump force [N] (2); force_limit: optional bound [N] it must not exceed.
      gravity: g [m/s^2]. Q, R: LQR weights. threshold: switch angle [rad] (0.17).
      k_x, x_max, k_v, v_max, barriers, barriers_always: as `make_swing_up`.
      friction_compensation: the feed-forward of Fig. 2 (``v_rest``, ``u_rest``: its
        rest threshold and breakaway ramp). latch: keep LQR once engaged. solver: LQR
        solver; None: ``"control"`` for concrete xi, ``"jax"`` under tracing.
      period: sample period [s] or None.
    Returns a `Controller` mapping the measured state to the force, feed-forward
    included. Raises ValueError naming a bad argument."""
    check_xi(xi)
    check_gravity(gravity)
    check_f_max(f_max, force_limit)
    Q, R = _weights(Q, R)
    if solver is None:
        solver = "control" if _concrete((xi, Q, R, gravity)) else "jax"
    gain = lqr_gain(xi, Q, R, gravity, solver=solver)
    swing = make_swing_up(
        xi, f_max=f_max, gravity=gravity, k_x=k_x, x_max=x_max, k_v=k_v, v_max=v_max,
        barriers=barriers, barriers_always=barriers_always, force_limit=force_limit,
        period=period,
    )
    balance = make_lqr(jnp.asarray(gain, dtype=float), period=period)
    controller = make_switching(swing, balance, threshold, latch=latch,
                                name="model_based")
    if friction_compensation:
        controller = make_friction_compensation(
            controller, coulomb, viscous, v_rest=v_rest, u_rest=u_rest
        )
    return controller


def model_based_from_params(params: CartPoleParams, **kwargs) -> Controller:
    """`make_model_based` from a plant's parameters (exact knowledge), one or a batch.

    Uses ``xi(params)``, ``params.coulomb_friction``, ``params.viscous_friction``,
    ``params.gravity`` and checks ``f_max`` against ``params.force_limit``. For a batch
    (leaves ``(B,)``) the controllers are built with the JAX LQR solver inside
    ``jax.vmap``, giving one `Controller` whose data carry the batch axis (evaluate
    with ``batched_controller=True``). Keyword arguments are those of
    `make_model_based` (scalars, shared by the batch).
    """
    if not isinstance(params, CartPoleParams):
        raise TypeError(f"params must be CartPoleParams, got {type(params)}")
    batch = params.batch_shape
    if "f_max" in kwargs:
        check_f_max(kwargs["f_max"], params.force_limit)
    else:
        check_f_max(DEFAULT_F_MAX, params.force_limit)
    if len(batch) == 0:
        return make_model_based(
            xi_of(params), params.coulomb_friction, params.viscous_friction,
            gravity=params.gravity, **kwargs,
        )
    if len(batch) != 1:
        raise ValueError(f"params must have batch shape () or (B,), got {batch}")
    check_xi(np.asarray(xi_of(params)), batched=True, name="xi(params)")
    kwargs = dict(kwargs, solver="jax")

    def build(p):
        return make_model_based(
            xi_of(p), p.coulomb_friction, p.viscous_friction, gravity=p.gravity,
            **kwargs,
        )

    return jax.vmap(build)(params)
