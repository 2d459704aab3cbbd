"""SAC's loss (Tonic's TwinCriticSoftQLearning and TwinCriticSoftDeterministicPolicyGradient
updaters) as a TorchRL `LossModule`: DDPGLoss with a squashed Gaussian actor and an entropy term.

The actor maps the observation to (loc, scale) of a Gaussian over pre-tanh actions u; the
action is tanh(u) and, as in Tonic,

    log pi(a | s) = sum_dims [log N(u; loc, scale) - log(1 - tanh(u)^2 + 1e-6)].

Critic: a' ~ pi(. | s') from the *online* actor (no gradient), y = r + d (min(Q1', Q2')(s', a')
- alpha log pi(a' | s')), loss MSE(Q1, y) + MSE(Q2, y). Actor: a ~ pi(. | s) reparameterized,
loss mean(alpha log pi(a | s) - min(Q1, Q2)(s, a)), through critics whose weights get no
gradient. alpha is fixed (Tonic: 0.2) or, with alpha="auto", learned as log alpha towards a
target entropy (default -|A|) by the loss -mean(log alpha (log pi + target)), added to the
actor loss (so one optimizer over the actor and log alpha steps both; Adam is per
parameter, so that equals two Adams with the same settings).

TorchRL's SACLoss was not configured: its TanhNormal uses the exact tanh log-det (with a
clamped "safe" tanh), not Tonic's 1e-6 correction; its target reads gamma and
`terminated` instead of the replay's n-step discount; and its update costs about a third
more than the same arithmetic written plainly (29 vs 22 ms on this CPU, reference/perf.md).
Tonic's SAC also keeps a target actor that it updates but never uses: it is left out here.
"""

import math

import torch
from torch import nn

from tonic_trl.losses.deterministic import DDPGLoss

_LOG_SQRT_2PI = 0.5 * math.log(2 * math.pi)


def squashed_sample(loc, scale, noise):
    """(tanh(u), log pi) for u = loc + scale * noise, the log-prob summed over the last dim."""
    actions = torch.tanh(loc + scale * noise)
    log_prob = -0.5 * noise.square() - scale.log() - _LOG_SQRT_2PI - torch.log(1 - actions.square() + 1e-6)
    return actions, log_prob.sum(-1)


class SACLoss(DDPGLoss):
    """Twin soft Q-learning and the soft policy gradient, fixed (default 0.2) or learned alpha."""

    def __init__(self, actor_network, qvalue_network, num_qvalue_nets=2, target_coeff=0.005, gamma=0.99,
                 alpha=0.2, initial_alpha=1.0, target_entropy=None):
        super().__init__(actor_network, qvalue_network, num_qvalue_nets, target_coeff, gamma)
        self._target_actor_network = None  # Tonic updates a target actor that nothing reads
        self._critic_parameters = list(self.qvalue_network.parameters())
        self._online, self._targets = self._critic_parameters, list(self._target_qvalue_network.parameters())
        self.learn_alpha = alpha == "auto"
        if self.learn_alpha:
            self.log_alpha = nn.Parameter(torch.tensor(math.log(initial_alpha)))
        else:
            self.register_buffer("log_alpha", torch.tensor(math.log(alpha)))
        self.target_entropy = target_entropy  # None: -(action size), known at the first batch

    @property
    def alpha(self):
        return self.log_alpha.detach().exp()

    def _noise(self, shape):
        """Standard normal noise of the reparameterized samples (the global generator)."""
        return torch.randn(shape)

    def _sample(self, tensordict):
        loc, scale = self.actor_network(*self._inputs(tensordict, self.actor_in_keys))
        return squashed_sample(loc, scale, self._noise(loc.shape))

    def critic_loss(self, tensordict):
        keys = self.tensor_keys
        next_state = tensordict.get("next")
        with torch.no_grad():
            next_actions, next_log_prob = self._sample(next_state)
            next_outputs = self._target_qvalue_network(*self._inputs(next_state, self.qvalue_in_keys, next_actions))
            next_values = self._values(next_outputs).min(0).values - self.alpha * next_log_prob
            targets = next_state.get(keys.reward)[..., 0] + self._discount(tensordict)[..., 0] * next_values
        outputs = self.qvalue_network(*self._inputs(tensordict, self.qvalue_in_keys))
        loss = self._critic_loss_from(outputs, targets)
        return loss, {"loss": loss.detach(), **self._critic_metrics(outputs)}

    def actor_loss(self, tensordict):
        actions, log_prob = self._sample(tensordict)
        critics = self._critic_parameters  # frozen for this pass, as in Tonic (no weight gradients)
        for parameter in critics:
            parameter.requires_grad_(False)
        try:
            outputs = self.qvalue_network(*self._inputs(tensordict, self.qvalue_in_keys, actions))
        finally:
            for parameter in critics:
                parameter.requires_grad_(True)
        loss = (self.alpha * log_prob - self._values(outputs).min(0).values).mean()
        metrics = {"loss": loss.detach()}
        if self.learn_alpha:
            target = -actions.shape[-1] if self.target_entropy is None else self.target_entropy
            alpha_loss = -(self.log_alpha * (log_prob.detach() + target)).mean()
            metrics.update(alpha_loss=alpha_loss.detach(), alpha=self.alpha, entropy=-log_prob.detach().mean())
            loss = loss + alpha_loss
        return loss, metrics
