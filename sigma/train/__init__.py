"""Sheaf-informed DQN training (DHC/SIGMA): actors with per-actor epsilon, prioritized sequence
replay with n-step returns, a double-DQN learner with the section loss, the curriculum, and
optional PIBT demonstrations (the expert's episodes, or DAgger labels on the policy's own
states) with a large-margin loss. Runs inline, on local processes or Ray.
"""

from .actor import ROLES, Actor, Curriculum, actor_epsilon, actor_roles
from .config import TrainConfig
from .learner import Learner, build_network
from .replay import Batch, Episode, SequenceReplay, SumTree
from .runner import evaluate, policy_for_recipe, train_inline, train_local

__all__ = [
    "ROLES",
    "Actor",
    "Batch",
    "Curriculum",
    "Episode",
    "Learner",
    "SequenceReplay",
    "SumTree",
    "TrainConfig",
    "actor_epsilon",
    "actor_roles",
    "build_network",
    "evaluate",
    "policy_for_recipe",
    "train_inline",
    "train_local",
]
