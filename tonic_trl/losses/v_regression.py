"""The on-policy critic loss (Tonic's VRegression): MSE between V(s) and the lambda-returns."""

from dataclasses import dataclass

from tensordict import TensorDict
from tensordict.utils import NestedKey
from torch.nn import functional
from torchrl.objectives import LossModule

from tonic_trl.losses.common import evaluate, inputs


class VRegressionLoss(LossModule):
    """loss_critic = mean((V(s) - G)^2); also "v", the mean predicted value.

    critic_network: a TensorDict module (e.g. a ValueOperator) writing V(s) [..., 1] under
    the "state_value" key."""

    @dataclass
    class _AcceptedKeys:
        value: NestedKey = "state_value"
        value_target: NestedKey = "value_target"

    default_keys = _AcceptedKeys

    def __init__(self, critic_network):
        super().__init__()
        self.critic_network = critic_network

    @property
    def in_keys(self):
        return [*self.critic_network.in_keys, self.tensor_keys.value_target]

    @property
    def out_keys(self):
        return ["loss_critic", "v"]

    def values(self, tensordict):
        """V(s) [..., 1] for the states of `tensordict`."""
        return evaluate(self.critic_network, inputs(self.critic_network, tensordict), self.tensor_keys.value)

    def forward(self, tensordict):
        values = self.values(tensordict)
        loss = functional.mse_loss(values, tensordict.get(self.tensor_keys.value_target))
        return TensorDict(loss_critic=loss, v=values.detach().mean())
