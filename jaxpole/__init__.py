"""jaxpole: a pure-JAX cart-pole study - simulator, identification, control, DDPG.

The plant, its integration and closed-loop simulation, the controller contract and the
batched evaluation are imported eagerly. The heavier parts (``sysid``, ``controllers``
model-based pieces, ``env``, ``rl``, ``experiments``) load on first use, so
``import jaxpole`` stays quick; every name in ``__all__`` resolves either way.
"""

import importlib

from jaxpole import dynamics, integrate, params, plant
from jaxpole.controller import Controller
from jaxpole.dynamics import derivative, pseudo_energy, total_energy, wrap_angle
from jaxpole.evaluate import FAILURE_NAMES, EpisodeMetrics, evaluate, summarize
from jaxpole.integrate import step
from jaxpole.params import (
    CartPoleParams,
    ParamRanges,
    is_valid,
    nominal,
    plant_from_xi,
    sample_params,
    stack_params,
    table3_ranges,
    xi,
)
from jaxpole.plant import Realism, lab_sensing, paper_sensor_noise
from jaxpole.simulate import Rollout, simulate, simulate_batch

__version__ = "0.1.0"

# name -> module that defines it, imported on first access
_LAZY = {
    "controllers": "jaxpole.controllers",
    "sysid": "jaxpole.sysid",
    "env": "jaxpole.env",
    "rl": "jaxpole.rl",
    "experiments": "jaxpole.experiments",
    "parallel": "jaxpole.parallel",
    "distributed": "jaxpole.distributed",
    "make": "jaxpole.env",
    "lqr_gain": "jaxpole.controllers",
    "make_model_based": "jaxpole.controllers",
    "model_based_from_params": "jaxpole.controllers",
    "make_switching": "jaxpole.controllers",
    "make_filtered": "jaxpole.controllers",
    "identify_friction": "jaxpole.sysid",
    "identify_inertial": "jaxpole.sysid",
    "load_policy": "jaxpole.rl",
    "train_pair": "jaxpole.rl",
    "evaluate_pair": "jaxpole.rl",
    "make_train": "jaxpole.rl",
    "TrainConfig": "jaxpole.rl",
}

__all__ = sorted(
    [
        "CartPoleParams",
        "Controller",
        "EpisodeMetrics",
        "FAILURE_NAMES",
        "ParamRanges",
        "Realism",
        "Rollout",
        "derivative",
        "dynamics",
        "evaluate",
        "integrate",
        "is_valid",
        "lab_sensing",
        "nominal",
        "plant_from_xi",
        "paper_sensor_noise",
        "params",
        "plant",
        "pseudo_energy",
        "sample_params",
        "simulate",
        "simulate_batch",
        "stack_params",
        "step",
        "summarize",
        "table3_ranges",
        "total_energy",
        "wrap_angle",
        "xi",
        *_LAZY,
    ]
)


def __getattr__(name):
    module_name = _LAZY.get(name)
    if module_name is None:
        raise AttributeError(f"module 'jaxpole' has no attribute {name!r}")
    module = importlib.import_module(module_name)
    value = module if module_name.rsplit(".", 1)[-1] == name else getattr(module, name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(__all__))
