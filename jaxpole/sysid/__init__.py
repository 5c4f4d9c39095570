"""System identification (Sec. 2.2-2.3): friction, inertial parameters, gradients.

* `identify_friction` (Eq. 5-14): constant-force pushes -> ``[M+m, F_c, k]`` by both
  of the paper's routes, plus a pole-corrected variant when theta is recorded.
* `identify_inertial` (Eq. 15-25): partial state-variable filtering -> ``xi``.
* `make_gradient_fit`: all parameters through the differentiable simulator (optax).
* `identify_free_swing`: a free swing (no drive): ``(J+ml^2)/ml``, ``d/ml``,
  ``ml/(M+m)`` from the pendulum equation alone (`jaxpole.sysid.free`).
* `validate`, `plant_for`, `derivative_ls`, `identify_derivative_ls`: multi-step
  prediction error of an identified model by jaxpole's simulator; the derivative +
  least-squares baseline, judged by the filter route's status rule
  (`jaxpole.sysid.validate`).
* `jaxpole.sysid.pipeline`: logs -> frozen reports (`identify_logs`,
  `IdentifyOptions`), what ``jaxpole identify`` prints and writes.
* `push_experiment`, `swing_experiment`, `closed_loop_log`: the identification
  experiments, simulated (the last a swing-up + balancing log as the rig writes it).
* `jaxpole.sysid.io`: CSV readers (jaxpole and complexpendulum formats).

Traced problems are int32 status codes (`jaxpole.sysid.status`, `status_message`).
"""

from jaxpole.sysid import io, pipeline, status
from jaxpole.sysid.experiments import (
    PAPER_PUSH_FORCES,
    PushData,
    RigLog,
    Sensing,
    SwingData,
    clean_sensing,
    closed_loop_log,
    push_experiment,
    realistic_sensing,
    rig_drive,
    sense,
    swing_experiment,
)
from jaxpole.sysid.free import FreeSwingResult, identify_free_swing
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
from jaxpole.sysid.pipeline import IdentifyOptions, identify_logs
from jaxpole.sysid.status import status_message
from jaxpole.sysid.validate import (
    Validation,
    derivative_ls,
    identify_derivative_ls,
    plant_for,
    validate,
)

__all__ = [
    "PAPER_PUSH_FORCES",
    "FrictionResult",
    "FreeSwingResult",
    "FrictionRoute",
    "GradientFit",
    "IdentifyOptions",
    "InertialResult",
    "PushData",
    "RigLog",
    "Sensing",
    "SwingData",
    "Validation",
    "clean_sensing",
    "closed_loop_log",
    "combine_pushes",
    "derivative_ls",
    "fit_push",
    "fit_result_params",
    "identify_derivative_ls",
    "identify_free_swing",
    "identify_friction",
    "identify_friction_arrays",
    "identify_inertial",
    "identify_inertial_arrays",
    "identify_logs",
    "initial_guess",
    "io",
    "make_gradient_fit",
    "pad_pushes",
    "pipeline",
    "plant_for",
    "prediction_loss",
    "push_experiment",
    "realistic_sensing",
    "rig_drive",
    "sense",
    "status",
    "status_message",
    "step_response_shape",
    "swing_experiment",
    "validate",
]
