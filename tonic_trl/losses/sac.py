"""SAC's loss (Tonic's TwinCriticSoftQLearning and TwinCriticSoftDeterministicPolicyGradient
updaters) as a TorchRL `LossModule`: twin critics, a stochastic actor and an entropy term.

The actor is a ProbabilisticActor (any distribution with rsample and log_prob, e.g.
TorchRL's TanhNormal); tonic_trl's default is `models.GaussianActor` with
`models.TanhNormal`, Tonic's squashed Gaussian:

    log pi(a | s) = sum_dims [log N(u; loc, scale) - log(1 - tanh(u)^2 + 1e-6)],  a = tanh(u).

Critic: a' ~ pi(. | s') from the *online* actor (no gradient), y = r + d (min(Q1', Q2')(s', a')
- alpha log pi(a' | s')), loss MSE(Q1, y) + MSE(Q2, y). Actor: a ~ pi(. | s) reparameterized,
loss mean(alpha log pi(a | s) - min(Q1, Q2)(s, a)), through critics whose weights get no
gradient. alpha is fixed (Tonic: 0.2) or, with alpha="auto", learned as log alpha towards a
target entropy (default -|A|) by loss_alpha = -mean(log alpha (log pi + target)), stepped
with the actor (Adam is per parameter, so one optimizer over both equals two).

TorchRL's SACLoss was not configured: its TanhNormal uses the exact tanh log-det (with a
clamped "safe" tanh), not Tonic's 1e-6 correction; its target reads gamma and
`terminated` instead of the replay's n-step discount; and its update costs more than the
same arithmetic written plainly (benchmark/results/interop.md). Tonic's SAC also keeps
a target actor that it updates but never uses: it is left out here.
"""

import math

import torch
from torch import nn

from tonic_trl.losses.common import OffPolicyLoss, distribution, log_prob, no_weight_gradients
from tonic_trl.losses.deterministic import DDPGLoss


class SACLoss(OffPolicyLoss):
    """Twin soft Q-learning and the soft policy gradient, fixed (default 0.2) or learned alpha."""

    _AcceptedKeys = DDPGLoss._AcceptedKeys
    default_keys = _AcceptedKeys
    in_keys = DDPGLoss.in_keys

    def __init__(self, actor_network, qvalue_network, num_qvalue_nets=2, target_coeff=0.005, gamma=0.99,
                 alpha=0.2, initial_alpha=1.0, target_entropy=None):
        super().__init__(actor_network, qvalue_network, num_qvalue_nets, target_coeff, gamma, target_actor=False)
        self.learn_alpha = alpha == "auto"
        if self.learn_alpha:
            self.log_alpha = nn.Parameter(torch.tensor(math.log(initial_alpha)))
        else:
            self.register_buffer("log_alpha", torch.tensor(math.log(alpha)))
        self.target_entropy = target_entropy  # None: -(action size), known at the first batch

    @property
    def alpha(self):
        return self.log_alpha.detach().exp()

    def values(self, outputs):
        return outputs[..., 0]

    def sample(self, tensordict):
        """(a, log pi(a | s)) with a ~ pi(. | s), reparameterized."""
        policy = distribution(self.actor_network, tensordict)
        actions = policy.rsample()
        return actions, log_prob(policy, actions)

    def target_values(self, tensordict):
        """y = r + d (min(Q1', Q2')(s', a') - alpha log pi(a' | s')), a' ~ pi(. | s')."""
        next_state = tensordict.get("next")
        next_actions, next_log_prob = self.sample(next_state)
        next_values = self.values(self.critic_outputs(next_state, next_actions, target=True)).min(0).values
        return self.reward(tensordict) + self.discount(tensordict) * (next_values - self.alpha * next_log_prob)

    critic_loss = DDPGLoss.critic_loss  # each critic's squared error to the soft target above

    def actor_loss(self, tensordict):
        actions, log_prob = self.sample(tensordict)
        with no_weight_gradients(self.qvalue_network):  # as in Tonic: the critics are constants here
            values = self.values(self.critic_outputs(tensordict, actions)).min(0).values
        output = {"loss_actor": (self.alpha * log_prob - values).mean()}
        if self.learn_alpha:
            target = -actions.shape[-1] if self.target_entropy is None else self.target_entropy
            output.update(loss_alpha=-(self.log_alpha * (log_prob.detach() + target)).mean(), alpha=self.alpha,
                          entropy=-log_prob.detach().mean())
        return output
