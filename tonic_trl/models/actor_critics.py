"""Containers of the networks an agent trains (Tonic's `models.ActorCritic` and friends)."""

from torch import nn


class ActorCritic(nn.Module):
    """An actor and a critic `Network` that share one observation normalizer, no targets.

    The encoders hold the normalizer by reference; this container registers it once, so
    its state_dict holds the weights and the normalizer's statistics with their counts."""

    def __init__(self, actor, critic, observation_normalizer=None):
        super().__init__()
        self.actor, self.critic = actor, critic
        self.observation_normalizer = observation_normalizer
