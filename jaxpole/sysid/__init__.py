"""System identification (Sec. 2.2-2.3): friction, inertial parameters, gradients.

* `identify_friction` (Eq. 5-14): constant-force pushes -> ``[M+m, F_c, k]`` by both
  of the paper's routes, plus a pole-corrected variant when theta is recorded.
* `identify_inertial` (Eq. 15-25): partial state-variable filtering -> ``xi``.
* `make_gradient_fit`: all parameters through the differentiable simulator (optax).
* `push_experiment`, `swing_experiment`: the identification experiments, simulated.
* `jaxpole.sysid.io`: CSV readers (jaxpole and complexpendulum formats).

Traced problems are int32 status codes (`jaxpole.sysid.status`, `status_message`).
"""

from jaxpole.sysid import io, status
from jaxpole.sysid.experiments import (
    PAPER_PUSH_FORCES,
    PushData,
    Sensing,
    SwingData,
    clean_sensing,
    push_experiment,
    realistic_sensing,
    sense,
    swing_experiment,
)
from jaxpole.sysid.friction import (
    FrictionResult,
    FrictionRoute,
    combine_pushes,
    fit_push,
    identify_friction,
    identify_friction_arrays,
    pad_pushes,
    step_response_shape,
)
from jaxpole.sysid.gradient import (
    GradientFit,
    fit_result_params,
    initial_guess,
    make_gradient_fit,
    prediction_loss,
)
from jaxpole.sysid.inertial import (
    InertialResult,
    identify_inertial,
    identify_inertial_arrays,
)
from jaxpole.sysid.status import status_message

__all__ = [
    "PAPER_PUSH_FORCES",
    "FrictionResult",
    "FrictionRoute",
    "GradientFit",
    "InertialResult",
    "PushData",
    "Sensing",
    "SwingData",
    "clean_sensing",
    "combine_pushes",
    "fit_push",
    "fit_result_params",
    "identify_friction",
    "identify_friction_arrays",
    "identify_inertial",
    "identify_inertial_arrays",
    "initial_guess",
    "io",
    "make_gradient_fit",
    "pad_pushes",
    "prediction_loss",
    "push_experiment",
    "realistic_sensing",
    "sense",
    "status",
    "status_message",
    "step_response_shape",
    "swing_experiment",
]
