"""The one container of the networks an agent trains (Tonic's `models.ActorCritic`)."""

from torch import nn


class ActorCritic(nn.Module):
    """An actor, its critic(s) and the observation normalizer they share (or None).

    The agent owns this module; its losses and optimizers refer to these very modules.
    `critic` is one TensorDict module (a ValueOperator; for several critics evaluated as
    one, over a `models.Ensemble`) or a list of them, kept as an `nn.ModuleList`. The
    encoders hold the normalizer by reference; this container registers it once, so its
    state_dict holds the weights and the normalizer's statistics with their counts."""

    def __init__(self, actor, critic, observation_normalizer=None):
        super().__init__()
        self.actor = actor
        self.critic = nn.ModuleList(critic) if isinstance(critic, (list, tuple)) else critic
        self.observation_normalizer = observation_normalizer
