"""SAC's loss (Tonic's TwinCriticSoftQLearning and TwinCriticSoftDeterministicPolicyGradient
updaters) as a TorchRL `LossModule`: twin critics, a stochastic actor and an entropy term.

The actor is a ProbabilisticActor (any distribution with rsample and log_prob, e.g.
TorchRL's TanhNormal, scored on its latent draw where it has `rsample_and_log_prob`);
tonic_trl's default is `models.GaussianActor` with `models.TanhNormal`, Tonic's squashed
Gaussian:

    log pi(a | s) = sum_dims [log N(u; loc, scale) - log(1 - tanh(u)^2 + 1e-6)],  a = tanh(u).

Critic: a' ~ pi(. | s') from the *online* actor (no gradient), y = r + d (min(Q1', Q2')(s', a')
- alpha log pi(a' | s')), loss MSE(Q1, y) + MSE(Q2, y). Actor: a ~ pi(. | s) reparameterized,
loss mean(alpha log pi(a | s) - min(Q1, Q2)(s, a)), through critics whose weights get no
gradient. alpha is fixed (Tonic: 0.2) or, with alpha="auto", learned as log alpha towards a
target entropy (default -|A|) by loss_alpha = -mean(log alpha (log pi + target)), stepped
with the actor (Adam is per parameter, so one optimizer over both equals two).

TorchRL's SACLoss was not configured: its TanhNormal uses the exact tanh log-det (with a
clamped "safe" tanh), not Tonic's 1e-6 correction; and its update costs more than the
same arithmetic written plainly (benchmark/results/speed_offpolicy.md). Tonic's SAC also keeps
a target actor that it updates but never uses: it is left out here.
"""

import math
from dataclasses import dataclass

import torch
from tensordict.utils import NestedKey
from torch import nn

from tonic_trl.losses.actions import action_size
from tonic_trl.losses.common import OffPolicyLoss, no_weight_gradients, reduce_batch
from tonic_trl.losses.reading import distribution, log_prob
from tonic_trl.losses.deterministic import DDPGLoss


class SACLoss(OffPolicyLoss):
    """Twin soft Q-learning and the soft policy gradient, fixed (default 0.2) or learned alpha.

    alpha by Tonic's keywords: `alpha` (a number: fixed; "auto": learned from `initial_alpha`,
    default 1.0); or by TorchRL's: `alpha_init` (default 1.0), learned unless `fixed_alpha`,
    kept in [`min_alpha`, `max_alpha`]. `target_entropy` None or "auto": -(action numel),
    from `action_spec` or the actor's spec where given, else from the batch's actions.
    `delay_actor` samples a' from a target actor (TorchRL's option; Tonic's and the default:
    the online one), `delay_qvalue` keeps the target critics (default)."""

    @dataclass
    class _AcceptedKeys(DDPGLoss._AcceptedKeys):
        value: NestedKey = "state_value"  # TorchRL's (its SAC v1 value network); not read
        log_prob: NestedKey = "action_log_prob"  # TorchRL's; not read (log pi is computed)

    default_keys = _AcceptedKeys

    def __init__(self, actor_network, qvalue_network, num_qvalue_nets=2, target_coeff=0.005, gamma=0.99,
                 alpha=None, initial_alpha=None, target_entropy=None, *, value_network=None, alpha_init=None,
                 fixed_alpha=None, min_alpha=None, max_alpha=None, action_spec=None, delay_actor=False,
                 delay_qvalue=True, **options):
        if value_network is not None:
            raise ValueError("SACLoss has no state-value network (TorchRL's SAC v1): give value_network=None")
        super().__init__(actor_network, qvalue_network, num_qvalue_nets, target_coeff, gamma, target_actor=delay_actor,
                         target_qvalue=delay_qvalue, **options)
        self.learn_alpha, initial = _alpha_setting(alpha, initial_alpha, alpha_init, fixed_alpha)
        if self.learn_alpha:
            self.log_alpha = nn.Parameter(torch.tensor(math.log(initial)))
        else:
            self.register_buffer("log_alpha", torch.tensor(math.log(initial)))
        self.log_alpha_bounds = None if min_alpha is None and max_alpha is None else (
            None if min_alpha is None else math.log(min_alpha), None if max_alpha is None else math.log(max_alpha))
        if target_entropy in (None, "auto"):  # None: -(action size), from the spec or else the first batch
            size = action_size(action_spec, actor_network, self.tensor_keys.action)
            target_entropy = None if size is None else -float(size)
        self.target_entropy = target_entropy

    @property
    def alpha(self):
        if self.log_alpha_bounds is not None:
            with torch.no_grad():
                self.log_alpha.clamp_(*self.log_alpha_bounds)
        return self.log_alpha.detach().exp()

    def values(self, outputs):
        return outputs[..., 0]

    def sample(self, tensordict, target=False):
        """(a, log pi(a | s)) with a ~ pi(. | s), reparameterized (pi': the target actor)."""
        policy = distribution(self.target_actor_network if target else self.actor_network, tensordict)
        joint = getattr(policy, "rsample_and_log_prob", None)  # TorchRL's: scored on its latent draw
        if joint is None:
            actions = policy.rsample()
            return actions, log_prob(policy, actions)
        actions, value = joint()
        return actions, value.sum(-1) if value.dim() == actions.dim() else value

    def target_values(self, tensordict):
        """y = r + d (min(Q1', Q2')(s', a') - alpha log pi(a' | s')), a' ~ pi(. | s'), [*batch]."""
        next_state = self.next_state(tensordict)
        next_actions, next_log_prob = self.sample(next_state, target=True)
        next_values = self.values(self.critic_outputs(next_state, next_actions, target=True)).min(0).values
        return self.reward(tensordict) + self.discount(tensordict) * (next_values - self.alpha * next_log_prob)

    critic_loss = DDPGLoss.critic_loss  # each critic's distance to the soft target above

    def actor_loss(self, tensordict):
        actions, log_prob = self.sample(tensordict)
        with no_weight_gradients(self.qvalue_network):  # as in Tonic: the critics are constants here
            values = self.values(self.critic_outputs(tensordict, actions)).min(0).values
        output = {"loss_actor": reduce_batch(self.alpha * log_prob - values, self.reduction)}
        if self.learn_alpha:
            target = -actions.shape[-1] if self.target_entropy is None else self.target_entropy
            output.update(loss_alpha=reduce_batch(-(self.log_alpha * (log_prob.detach() + target)), self.reduction),
                          alpha=self.alpha, entropy=-log_prob.detach().mean())
        return output


def _alpha_setting(alpha, initial_alpha, alpha_init, fixed_alpha):
    """(learned?, initial alpha) from Tonic's keywords or TorchRL's (one set)."""
    if alpha_init is not None or fixed_alpha is not None:
        if alpha is not None or initial_alpha is not None:
            raise ValueError("give alpha by Tonic's keywords (alpha, initial_alpha) or TorchRL's "
                             "(alpha_init, fixed_alpha), not both")
        return not fixed_alpha, 1.0 if alpha_init is None else alpha_init
    alpha = 0.2 if alpha is None else alpha
    if alpha == "auto":
        return True, 1.0 if initial_alpha is None else initial_alpha
    return False, alpha
