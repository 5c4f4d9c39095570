"""Massively parallel DDPG for the paper's two agents (Sec. 4): the agent
(`make_agent`), the training run (`make_train`), the host driver (`run_training`;
`TrainingRun` and `run_side_by_side` for runs that train beside each other),
checkpoints, the exported policies, the named recipes (`jaxpole.rl.recipes`) and
the pair's training (`train_pair`)."""

from jaxpole.rl.agent import Hyper, critic_target, make_agent, td_loss
from jaxpole.rl.checkpoint import (
    export_policy,
    load_actor,
    restore_latest,
    save_checkpoint,
)
from jaxpole.rl.config import EnvConfig, TrainConfig, paper_config
from jaxpole.rl.driver import TrainingRun, run_side_by_side, run_training
from jaxpole.rl.envs import Balancer, load_balancer, make_env
from jaxpole.rl.evaluation import evaluate_pair, lab_realism
from jaxpole.rl.nstep import n_step_transition
from jaxpole.rl.policy import (
    controller_from_files,
    load_policy,
    make_composite,
    make_policy_controller,
)
from jaxpole.rl.recipes import RECIPES, Recipe, pair_configs
from jaxpole.rl.replay import ReplayBuffer, Transition, make_replay
from jaxpole.rl.train import TrainState, check_finite, make_train

__all__ = [
    "RECIPES",
    "Balancer",
    "EnvConfig",
    "Hyper",
    "Recipe",
    "ReplayBuffer",
    "TrainConfig",
    "TrainState",
    "TrainingRun",
    "Transition",
    "check_finite",
    "controller_from_files",
    "critic_target",
    "evaluate_pair",
    "export_policy",
    "lab_realism",
    "load_balancer",
    "load_actor",
    "load_policy",
    "make_agent",
    "make_composite",
    "make_env",
    "make_policy_controller",
    "make_replay",
    "make_train",
    "n_step_transition",
    "pair_configs",
    "paper_config",
    "restore_latest",
    "run_side_by_side",
    "run_training",
    "save_checkpoint",
    "td_loss",
    "train_pair",
]


def __getattr__(name):
    # loaded on first use: `jaxpole.rl.pair` imports the driver and its checkpoints
    if name == "train_pair":
        from jaxpole.rl import pair

        return getattr(pair, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
