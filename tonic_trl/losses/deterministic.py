"""DDPG's and TD3's losses (Tonic's DeterministicQLearning, TwinCriticDeterministicQLearning
and DeterministicPolicyGradient updaters) as TorchRL `LossModule`s.

The networks are plain modules: the actor maps the observation to an action in [-1, 1],
a critic maps (observation, action) to [..., 1]. TensorDictModules work too (their
`in_keys` say which entries to read, the action key is replaced by the actor's action).
The critics are held as one `models.Ensemble` (twin critics in one batched pass), the
target networks are copies updated by `update_targets()` (Polyak, one foreach lerp).

A batch holds "observation", "action", ("next", "observation"), ("next", "reward") and
("next", "discount") = gamma^k (1 - terminated) as `replays.Buffer` stores it; without a
discount entry, gamma * (1 - ("next", "terminated")) is used (a plain TorchRL replay).

`critic_loss(td)` and `actor_loss(td)` return (loss, metrics) so an agent can order its
optimizer steps (TD3's delay); `forward(td)` returns both in a TensorDict
(loss_actor + loss_qvalue can be summed: the actor loss sees detached critic weights).
TorchRL's DDPGLoss/TD3Loss were not used: they need `delay_actor=True` and
`loss_function="l2"` to match Tonic, and cost about 45% more per update.
"""

import copy
from dataclasses import dataclass

import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey
from torchrl.objectives import LossModule

from tonic_trl.models.ensemble import Ensemble


def _unwrap(network, default_keys):
    """(module, in_keys) of a TensorDictModule or a plain module."""
    if isinstance(network, TensorDictModuleBase) and hasattr(network, "module"):
        return network.module, list(network.in_keys)
    return network, list(default_keys)


class DDPGLoss(LossModule):
    """Critic: MSE(Q(s, a), r + d Q'(s', mu'(s'))) with target actor and critic. Actor:
    -mean Q(s, mu(s)). `qvalue_network`: one critic, a list of critics (an ensemble,
    each trained on the same target) or an `Ensemble`."""

    @dataclass
    class _AcceptedKeys:
        observation: NestedKey = "observation"
        action: NestedKey = "action"
        reward: NestedKey = "reward"
        discount: NestedKey = "discount"
        terminated: NestedKey = "terminated"

    default_keys = _AcceptedKeys

    def __init__(self, actor_network, qvalue_network, num_qvalue_nets=1, target_coeff=0.005, gamma=0.99):
        super().__init__()
        self.actor_network, self.actor_in_keys = _unwrap(actor_network, ["observation"])
        networks = list(qvalue_network) if isinstance(qvalue_network, (list, tuple)) else [qvalue_network]
        self.qvalue_in_keys = _unwrap(networks[0], ["observation", "action"])[1]
        modules = [_unwrap(network, ())[0] for network in networks]
        if len(modules) == 1 and not isinstance(modules[0], Ensemble):
            modules = _copies(modules[0], num_qvalue_nets)
        self.qvalue_network = modules[0] if isinstance(modules[0], Ensemble) else Ensemble(modules)
        self._target_actor_network = _frozen_copy(self.actor_network)
        self._target_qvalue_network = _frozen_copy(self.qvalue_network)
        self.target_coeff, self.gamma = target_coeff, gamma
        self._online = [*self.actor_network.parameters(), *self.qvalue_network.parameters()]
        self._targets = [*self._target_actor_network.parameters(), *self._target_qvalue_network.parameters()]

    @property
    def target_actor_network(self):
        return self._target_actor_network

    @property
    def target_qvalue_network(self):
        return self._target_qvalue_network

    @property
    def in_keys(self):
        keys = self.tensor_keys
        return list(dict.fromkeys([*self.actor_in_keys, *self.qvalue_in_keys,
                                   *(("next", key) for key in self.actor_in_keys),
                                   ("next", keys.reward), ("next", keys.discount)]))

    @property
    def out_keys(self):
        return ["loss_actor", "loss_qvalue"]

    @torch.no_grad()
    def update_targets(self):
        """target <- (1 - target_coeff) target + target_coeff online, actor and critics."""
        torch._foreach_lerp_(self._targets, self._online, self.target_coeff)

    # Pieces the subclasses change.
    def _inputs(self, tensordict, keys, action=None):
        action_key = self.tensor_keys.action
        return [action if key == action_key and action is not None else tensordict.get(key) for key in keys]

    def _discount(self, tensordict):
        keys = self.tensor_keys
        discount = tensordict.get(("next", keys.discount), None)
        if discount is None:
            discount = self.gamma * (~tensordict.get(("next", keys.terminated))).to(torch.float32)
        return discount

    def _next_actions(self, next_state):
        return self._target_actor_network(*self._inputs(next_state, self.actor_in_keys))

    def _values(self, outputs):
        """Critic outputs [N, B, ...] -> values [N, B]."""
        return outputs[..., 0]

    def _targets_from(self, next_outputs, reward, discount):
        """The regression target [B] from the target critics' outputs at (s', a')."""
        return reward + discount * self._values(next_outputs).min(0).values

    def _critic_loss_from(self, outputs, targets):
        return (self._values(outputs) - targets).square().mean(-1).sum()

    def _critic_metrics(self, outputs):
        values = self._values(outputs).detach().mean(-1)
        if values.shape[0] == 1:
            return {"q": values[0]}
        return {f"q{index + 1}": value for index, value in enumerate(values)}

    # The losses.
    def critic_loss(self, tensordict):
        keys = self.tensor_keys
        next_state = tensordict.get("next")
        with torch.no_grad():
            next_actions = self._next_actions(next_state)
            next_outputs = self._target_qvalue_network(*self._inputs(next_state, self.qvalue_in_keys, next_actions))
            targets = self._targets_from(next_outputs, next_state.get(keys.reward)[..., 0],
                                         self._discount(tensordict)[..., 0])
        outputs = self.qvalue_network(*self._inputs(tensordict, self.qvalue_in_keys))
        loss = self._critic_loss_from(outputs, targets)
        return loss, {"loss": loss.detach(), **self._critic_metrics(outputs)}

    def actor_loss(self, tensordict):
        actions = self.actor_network(*self._inputs(tensordict, self.actor_in_keys))
        with self.qvalue_network.member(0):  # critic 1, detached weights
            outputs = self.qvalue_network(*self._inputs(tensordict, self.qvalue_in_keys, actions))
        loss = -self._values(outputs).mean()
        return loss, {"loss": loss.detach()}

    def forward(self, tensordict):
        critic_loss, critic_metrics = self.critic_loss(tensordict)
        actor_loss, _ = self.actor_loss(tensordict)
        return TensorDict({"loss_actor": actor_loss, "loss_qvalue": critic_loss,
                           **{key: value for key, value in critic_metrics.items() if key != "loss"}})


class TD3Loss(DDPGLoss):
    """DDPG with twin critics and target policy smoothing: a' = clip(mu'(s') + clip(0.2 e,
    -0.5, 0.5), -1, 1), y = r + d min(Q1', Q2')(s', a'), loss MSE(Q1, y) + MSE(Q2, y). The
    actor uses critic 1; the delay of actor and target updates is the agent's."""

    def __init__(self, actor_network, qvalue_network, num_qvalue_nets=2, target_coeff=0.005, gamma=0.99,
                 target_action_noise=0.2, target_action_noise_clip=0.5):
        super().__init__(actor_network, qvalue_network, num_qvalue_nets, target_coeff, gamma)
        self.target_action_noise, self.target_action_noise_clip = target_action_noise, target_action_noise_clip

    def _next_actions(self, next_state):
        actions = super()._next_actions(next_state)
        noise = (torch.randn_like(actions) * self.target_action_noise).clamp(
            -self.target_action_noise_clip, self.target_action_noise_clip)
        return (actions + noise).clamp(-1, 1)


def _frozen_copy(module):
    copied = copy.deepcopy(module)  # deepcopy keeps a shared normalizer shared
    copied.requires_grad_(False)
    return copied


def _copies(module, number):
    """`number` critics like `module`, each freshly initialized (as TorchRL's losses do)."""
    copies = [module]
    for _ in range(number - 1):
        copied = copy.deepcopy(module)
        for layer in copied.modules():
            if hasattr(layer, "reset_parameters"):
                layer.reset_parameters()
        copies.append(copied)
    return copies
