"""Massively parallel DDPG for the paper's two agents (Sec. 4): networks, replay,
noise, losses, the jitted training loop, checkpoints and the composite policy."""

from jaxpole.rl.checkpoint import (
    Checkpointer,
    export_policy,
    load_actor,
    restore_checkpoint,
    save_checkpoint,
)
from jaxpole.rl.config import TrainConfig, paper_config, stable_config
from jaxpole.rl.ddpg import critic_target, make_ddpg, soft_update, td_loss
from jaxpole.rl.evaluation import evaluate_pair, lab_realism
from jaxpole.rl.policy import (
    controller_from_files,
    load_policy,
    make_composite,
    make_policy_controller,
)
from jaxpole.rl.replay import ReplayBuffer, Transition, make_replay
from jaxpole.rl.train import TrainState, check_finite, make_train, n_step_transition

__all__ = [
    "Checkpointer",
    "ReplayBuffer",
    "TrainConfig",
    "TrainState",
    "Transition",
    "check_finite",
    "controller_from_files",
    "critic_target",
    "evaluate_pair",
    "export_policy",
    "lab_realism",
    "load_actor",
    "load_policy",
    "make_composite",
    "make_ddpg",
    "make_policy_controller",
    "make_replay",
    "make_train",
    "n_step_transition",
    "pair_configs",
    "paper_config",
    "restore_checkpoint",
    "save_checkpoint",
    "soft_update",
    "stable_config",
    "swingup_candidates",
    "td_loss",
    "train_pair",
]


def __getattr__(name):
    # `jaxpole.rl.pair` is also a script (``python -m jaxpole.rl.pair``): imported
    # here eagerly, runpy would warn that it ran a module already imported
    if name in ("pair_configs", "swingup_candidates", "train_pair"):
        from jaxpole.rl import pair

        return getattr(pair, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
