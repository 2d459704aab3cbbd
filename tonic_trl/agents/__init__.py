"""Agents. Each one implements the protocol of `Agent`."""

from tonic_trl.agents.agent import Agent
from tonic_trl.agents.basic import Constant, NormalRandom, OrnsteinUhlenbeck, UniformRandom

__all__ = ["Agent", "Constant", "NormalRandom", "OrnsteinUhlenbeck", "UniformRandom"]
