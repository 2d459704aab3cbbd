"""DDPG's and TD3's losses (Tonic's DeterministicQLearning, TwinCriticDeterministicQLearning
and DeterministicPolicyGradient updaters) as TorchRL `LossModule`s.

The actor is a TensorDict module writing the action (in [-1, 1]); a critic reads the
observation and the action by its in_keys and writes "state_action_value" [..., 1]
(`OffPolicyLoss` says how modules, lists of critics and ensembles are read).

A batch holds the actor's and critics' inputs, the action, ("next", ...) of them,
("next", "reward") and ("next", "discount") = gamma^k (1 - terminated) as
`replays.Buffer` stores it; without a discount entry, gamma * (1 - ("next", "terminated"))
is used (a plain TorchRL replay). With a "priority_weight" entry (prioritized replay) each
sample's critic error is weighted by it; the per-sample TD error |Q - y| (the largest over
critics) is written to the batch's "td_error".

TorchRL's DDPGLoss/TD3Loss were not used: they need `delay_actor=True` and
`loss_function="l2"` to match Tonic, and cost more per update (benchmark/results/interop.md).
"""

from dataclasses import dataclass

import torch
from tensordict.utils import NestedKey

from tonic_trl.losses.common import OffPolicyLoss


class DDPGLoss(OffPolicyLoss):
    """Critic: y = r + d Q'(s', mu'(s')) (target actor and critic), loss sum_i mean_B (Q_i(s, a) - y_i)^2
    (each critic of an ensemble on its own target). Actor: -mean_B Q_1(s, mu(s))."""

    @dataclass
    class _AcceptedKeys:
        action: NestedKey = "action"
        state_action_value: NestedKey = "state_action_value"
        reward: NestedKey = "reward"
        discount: NestedKey = "discount"
        terminated: NestedKey = "terminated"
        priority: NestedKey = "td_error"
        priority_weight: NestedKey = "priority_weight"

    default_keys = _AcceptedKeys

    def __init__(self, actor_network, qvalue_network, num_qvalue_nets=1, target_coeff=0.005, gamma=0.99):
        super().__init__(actor_network, qvalue_network, num_qvalue_nets, target_coeff, gamma)

    @property
    def in_keys(self):
        keys = self.tensor_keys
        observed = [*self.actor_network.in_keys, *(key for critic in self.qvalue_network for key in critic.in_keys)]
        return list(dict.fromkeys([*observed, *(("next", key) for key in observed if key != keys.action),
                                   ("next", keys.reward), ("next", keys.discount)]))

    def values(self, outputs):
        """Critic outputs [N, B, 1] -> values [N, B]."""
        return outputs[..., 0]

    def next_action(self, next_state):
        """a' = mu'(s')."""
        return self.action(next_state, target=True)

    def target_values(self, tensordict):
        """y = r + d Q'(s', a'), one per critic [N, B]."""
        next_state = tensordict.get("next")
        next_values = self.values(self.critic_outputs(next_state, self.next_action(next_state), target=True))
        return self.reward(tensordict) + self.discount(tensordict) * next_values

    def critic_loss(self, tensordict):
        with torch.no_grad():
            targets = self.target_values(tensordict)
        values = self.values(self.critic_outputs(tensordict))
        errors = values - targets
        return {"loss_qvalue": self.reduce(errors.square(), errors.abs, tensordict), **_means(values)}

    def actor_loss(self, tensordict):
        values = self.values(self.critic_outputs(tensordict, self.action(tensordict), first=True))
        return {"loss_actor": -values.mean()}


class TD3Loss(DDPGLoss):
    """DDPG with twin critics and target policy smoothing: a' = clip(mu'(s') + clip(0.2 e,
    -0.5, 0.5), -1, 1), y = r + d min(Q1', Q2')(s', a'), loss MSE(Q1, y) + MSE(Q2, y). The
    actor uses critic 1; the delay of actor and target updates is the agent's."""

    def __init__(self, actor_network, qvalue_network, num_qvalue_nets=2, target_coeff=0.005, gamma=0.99,
                 target_action_noise=0.2, target_action_noise_clip=0.5):
        super().__init__(actor_network, qvalue_network, num_qvalue_nets, target_coeff, gamma)
        self.target_action_noise, self.target_action_noise_clip = target_action_noise, target_action_noise_clip

    def next_action(self, next_state):
        actions = super().next_action(next_state)
        noise = (torch.randn_like(actions) * self.target_action_noise).clamp(
            -self.target_action_noise_clip, self.target_action_noise_clip)
        return (actions + noise).clamp(-1, 1)

    def target_values(self, tensordict):
        """y = r + d min(Q1', Q2')(s', a'), [B]."""
        next_state = tensordict.get("next")
        next_values = self.values(self.critic_outputs(next_state, self.next_action(next_state), target=True))
        return self.reward(tensordict) + self.discount(tensordict) * next_values.min(0).values


def _means(values):
    """The critics' batch-mean values: "q" for one, "q1", "q2", ... for several."""
    values = values.detach().mean(-1)
    if values.shape[0] == 1:
        return {"q": values[0]}
    return {f"q{index + 1}": value for index, value in enumerate(values.unbind(0))}  # (one op, not a select each)
