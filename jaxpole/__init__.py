"""jaxpole: a pure-JAX cart-pole study - simulator, identification, control, DDPG."""

from jaxpole import dynamics, integrate, params, plant, simulate as _simulate_module
from jaxpole.controllers.base import Controller
from jaxpole.dynamics import derivative, pseudo_energy, total_energy, wrap_angle
from jaxpole.integrate import step
from jaxpole.params import (
    CartPoleParams,
    ParamRanges,
    is_valid,
    sample_params,
    stack_params,
    table3_ranges,
    xi,
)
from jaxpole.plant import Realism, paper_sensor_noise
from jaxpole.simulate import Rollout, simulate, simulate_batch

__version__ = "0.1.0"

__all__ = [
    "CartPoleParams",
    "Controller",
    "ParamRanges",
    "Realism",
    "Rollout",
    "derivative",
    "dynamics",
    "integrate",
    "is_valid",
    "paper_sensor_noise",
    "params",
    "plant",
    "pseudo_energy",
    "sample_params",
    "simulate",
    "simulate_batch",
    "stack_params",
    "step",
    "table3_ranges",
    "total_energy",
    "wrap_angle",
    "xi",
]
del _simulate_module
