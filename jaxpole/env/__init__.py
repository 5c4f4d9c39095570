"""The RL view of the cart-pole: an environment core (`CartPole`, Eq. 40/41) and
wrappers that own their state (noise, the EKF, an observation history, the hand-over
to a balancer). See `jaxpole.env.core` and `jaxpole.env.wrappers`.

    from jaxpole import env as E
    core = E.CartPole(task="swingup")
    params = core.default_params
    obs, state = core.reset(key, params)
    obs, state, reward, terminated, truncated, info = core.step(key, state, a, params)

The gymnax face is `jaxpole.env.gymnax` (`make`), the Gymnasium face
`jaxpole.env.gymnasium`; both need their optional extra.
"""

from jaxpole.env.core import (
    INITIAL_RANGES,
    MIRROR_SIGNS,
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
    mirror_features,
    plant_features,
    uniform16,
)
from jaxpole.env.wrappers import (
    FilteredObservation,
    FilteredState,
    Handover,
    HandoverParams,
    HandoverState,
    HangingStarts,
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
    "HandoverParams",
    "HandoverState",
    "HangingStarts",
    "HistoryState",
    "INITIAL_RANGES",
    "MIRROR_SIGNS",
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
    "mirror_features",
    "plant_features",
    "uniform16",
]
