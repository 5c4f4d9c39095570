"""Controllers: constant and linear feedback, model-based control, swing-up, an EKF
observer. Their contract, `Controller`, is `jaxpole.controller`."""

from jaxpole.controllers.base import make_constant, make_linear_feedback
from jaxpole.controllers.friction import (
    friction_feedforward,
    make_friction_compensation,
)
from jaxpole.controllers.lqr import (
    PAPER_Q,
    PAPER_R,
    linearize,
    lqr_gain,
    lqr_gain_jax,
    make_lqr,
    solve_care,
)
from jaxpole.controllers.model_based import make_model_based, model_based_from_params
from jaxpole.controllers.mpc import make_mpc
from jaxpole.controllers.observer import (
    acceleration_covariance,
    make_filtered,
    measurement_covariance,
)
from jaxpole.controllers.swing_up import (
    barrier,
    make_swing_up,
    pseudo_energy_xi,
    swing_up_force,
)
from jaxpole.controllers.switching import make_switching

__all__ = [
    "PAPER_Q",
    "PAPER_R",
    "acceleration_covariance",
    "barrier",
    "friction_feedforward",
    "linearize",
    "lqr_gain",
    "lqr_gain_jax",
    "make_constant",
    "make_filtered",
    "make_friction_compensation",
    "make_linear_feedback",
    "make_lqr",
    "make_model_based",
    "make_mpc",
    "make_swing_up",
    "measurement_covariance",
    "make_switching",
    "model_based_from_params",
    "pseudo_energy_xi",
    "solve_care",
    "swing_up_force",
]
