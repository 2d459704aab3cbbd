"""Environments: Tonic's builders as TorchRL envs, plus `distribute` for batched workers."""

from tonic_trl.envs.builders import Bullet, ControlSuite, Gym
from tonic_trl.envs.distributed import distribute
from tonic_trl.envs.env import TonicEnv
from tonic_trl.envs.transforms import TimeFeature

__all__ = ["Gym", "Bullet", "ControlSuite", "distribute", "TonicEnv", "TimeFeature"]
