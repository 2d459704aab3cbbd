"""Agents. Each one implements the protocol of `Agent`."""

from tonic_trl.agents.agent import ActionSpecError, Agent
from tonic_trl.agents.basic import Constant, NormalRandom, OrnsteinUhlenbeck, UniformRandom

__all__ = ["ActionSpecError", "Agent", "Constant", "NormalRandom", "OrnsteinUhlenbeck", "UniformRandom"]

from tonic_trl.agents.a2c import A2C  # noqa: E402
from tonic_trl.agents.ppo import PPO  # noqa: E402
from tonic_trl.agents.trpo import TRPO  # noqa: E402

__all__ += ["A2C", "PPO", "TRPO"]

from tonic_trl.agents.ddpg import DDPG  # noqa: E402
from tonic_trl.agents.td3 import TD3  # noqa: E402
from tonic_trl.agents.d4pg import D4PG  # noqa: E402
from tonic_trl.agents.td4 import TD4  # noqa: E402
from tonic_trl.agents.drqv2 import DrQv2  # noqa: E402

__all__ += ["DDPG", "TD3", "D4PG", "TD4", "DrQv2"]

from tonic_trl.agents.sac import SAC  # noqa: E402
from tonic_trl.agents.mpo import MPO  # noqa: E402

__all__ += ["SAC", "MPO"]

from tonic_trl.agents.dqn import DQN  # noqa: E402
from tonic_trl.agents.decqn import DecQN  # noqa: E402

__all__ += ["DQN", "DecQN"]

from tonic_trl.agents import atari  # noqa: E402,F401  (the Atari presets: agents.atari.DQN(), agents.atari.PPO())
