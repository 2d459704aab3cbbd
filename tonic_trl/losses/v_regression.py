"""The on-policy critic loss (Tonic's VRegression): MSE between V(s) and the lambda-returns."""

from dataclasses import dataclass

from tensordict import TensorDict
from tensordict.utils import NestedKey
from torch.nn import functional
from torchrl.objectives import LossModule


class VRegressionLoss(LossModule):
    """loss_critic = mean((V(s) - G)^2); also "v", the mean predicted value.

    critic_network: a plain module, observation -> V(s) of shape [..., 1]."""

    @dataclass
    class _AcceptedKeys:
        observation: NestedKey = "observation"
        value_target: NestedKey = "value_target"

    default_keys = _AcceptedKeys

    def __init__(self, critic_network):
        super().__init__()
        self.critic_network = critic_network

    def forward(self, tensordict):
        values = self.critic_network(tensordict.get(self.tensor_keys.observation))
        loss = functional.mse_loss(values, tensordict.get(self.tensor_keys.value_target))
        return TensorDict(loss_critic=loss, v=values.detach().mean())
