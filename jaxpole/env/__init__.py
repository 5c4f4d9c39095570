"""The RL view of the cart-pole: an environment core (`CartPole`, Eq. 40/41) and
wrappers that own their state (noise, the EKF, an observation history, the hand-over
to a balancer). See `jaxpole.env.core` and `jaxpole.env.wrappers`.

    from jaxpole import env as E
    core = E.CartPole(task="swingup")
    params = core.default_params
    obs, state = core.reset(key, params)
    obs, state, reward, terminated, truncated, info = core.step(key, state, a, params)

The functional API of the previous ``jaxpole/env.py`` (``make_env_params``,
``reset``, ``step``, ``SENSOR_SAMPLES``, ...) is re-exported from
``jaxpole.env._legacy`` for the trainer until it moves to the core; it goes then.
"""

from jaxpole.env._legacy import (  # transition: the trainer's old functional API
    CRASH_PENALTIES,
    FILTER_STARTS,
    NOISE_SPACES,
    SENSOR_SAMPLES,
    FilterEstimate,
    make_env,
    make_env_params,
    measure,
    observe,
    reset,
    reward_and_termination,
    step,
)
from jaxpole.env._legacy import EnvParams as LegacyEnvParams
from jaxpole.env._legacy import EnvState as LegacyEnvState
from jaxpole.env.core import (
    INITIAL_RANGES,
    OBS_SIZE,
    REWARD_WEIGHTS,
    SUCCESS_ANGLE,
    TASKS,
    CartPole,
    Environment,
    EnvParams,
    EnvState,
    check_action,
    features,
    plant_features,
    uniform16,
)
from jaxpole.env.wrappers import (
    FilteredObservation,
    FilteredState,
    Handover,
    HandoverState,
    HistoryState,
    ObservationHistory,
    ObservationNoise,
    Wrapper,
)


def make(env_id: str, **kwargs):
    """``(env, params)`` of a registered task as a gymnax environment (needs gymnax,
    ``pip install jaxpole[gymnax]``): ``"CartPoleSwingUp-v0"`` or
    ``"CartPoleBalance-v0"``; see `jaxpole.env.gymnax.make`."""
    try:
        from jaxpole.env import gymnax as _gymnax
    except ImportError as err:
        raise ImportError(
            "jaxpole.env.make needs gymnax: pip install 'jaxpole[gymnax]'") from err
    return _gymnax.make(env_id, **kwargs)


__all__ = [
    "CartPole",
    "EnvParams",
    "EnvState",
    "Environment",
    "FilteredObservation",
    "FilteredState",
    "Handover",
    "HandoverState",
    "HistoryState",
    "INITIAL_RANGES",
    "OBS_SIZE",
    "ObservationHistory",
    "ObservationNoise",
    "REWARD_WEIGHTS",
    "SUCCESS_ANGLE",
    "TASKS",
    "Wrapper",
    "check_action",
    "make",
    "features",
    "plant_features",
    "uniform16",
    # transition (jaxpole.env._legacy)
    "CRASH_PENALTIES",
    "FILTER_STARTS",
    "FilterEstimate",
    "LegacyEnvParams",
    "LegacyEnvState",
    "NOISE_SPACES",
    "SENSOR_SAMPLES",
    "make_env",
    "make_env_params",
    "measure",
    "observe",
    "reset",
    "reward_and_termination",
    "step",
]
