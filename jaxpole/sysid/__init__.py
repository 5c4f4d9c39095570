"""System identification (Sec. 2.2-2.3): friction, inertial parameters, gradients."""

from jaxpole.sysid import status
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
from jaxpole.sysid.status import status_message

__all__ = [
    "PAPER_PUSH_FORCES",
    "FrictionResult",
    "FrictionRoute",
    "PushData",
    "Sensing",
    "SwingData",
    "clean_sensing",
    "combine_pushes",
    "fit_push",
    "identify_friction",
    "identify_friction_arrays",
    "pad_pushes",
    "push_experiment",
    "realistic_sensing",
    "sense",
    "status",
    "status_message",
    "step_response_shape",
    "swing_experiment",
]
