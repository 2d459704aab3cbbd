"""Environments: Tonic's builders as TorchRL envs, its rules as TorchRL transforms (`wrap`),
plus `distribute` for batched workers."""

from tonic_trl.envs.atari import Atari
from tonic_trl.envs.builders import Bullet, ControlSuite, Gym
from tonic_trl.envs.distributed import distribute
from tonic_trl.envs.env import TonicEnv
from tonic_trl.envs.transforms import ActionRescale, ObservationKeys, TimeFeature, Timeouts
from tonic_trl.envs.wrap import TonicTransformedEnv, wrap

__all__ = ["Atari", "Gym", "Bullet", "ControlSuite", "distribute", "wrap", "TonicEnv", "TonicTransformedEnv",
           "ActionRescale", "Timeouts", "TimeFeature", "ObservationKeys"]
