"""MPO's losses (Abdolmaleki et al., 2018, https://arxiv.org/abs/1806.06920, with MO-MPO's
action penalization, https://arxiv.org/abs/2005.07513) as a TorchRL `LossModule`, following
Tonic's MaximumAPosterioriPolicyOptimization and ExpectedSARSA updaters (Tonic §1.5).

Shapes: B states (any batch shape: every mean is over all its dims), N sampled actions per
state, A action dims. The actor maps observations to (loc, scale) of a diagonal Gaussian; the
critic maps (observation, action) to [..., 1]. A, the size of the per-dim duals, is
`action_size`, or the last dim of `action_spec` or of the actor's spec (a Composite: its
action entry), or else the first batch's Gaussian's (the duals are sized then; an optimizer
given `dual_parameters()` before keeps them).
The critic reads (observation, action); the target copies and the Polyak update are
`OffPolicyLoss`'s (one critic).

Critic (ExpectedSARSA): y = r + d mean_N Q'(s', a'_n) with a'_n ~ pi'(. | s') (target
actor and critic), loss MSE(Q(s, a), y).

Actor and duals, from one backward pass on the sum of the terms, for the states s:
 1. every dual is clamped from below at `min_log_dual` (they are mapped by softplus + 1e-8);
 2. a_n ~ pi'(. | s) and q_n = Q'(s, a_n), [N, B], without gradients;
 3. E-step: w = softmax_N(q / eta), with the temperature loss
    eta (epsilon + mean_B logsumexp_N(q / eta) - log N) (the gradient reaches eta through
    both places, never q or w);
 4. action penalization: the same with costs c_n = -||a_n - clip(a_n, low, high)|| (the spec's bounds, else [-1, 1]), its own
    temperature and epsilon_penalty; its weights are added to w, its loss to the temperature loss;
 5. M-step with decoupled mean and std: the "fixed std" policy N(mu, sigma') and the
    "fixed mean" policy N(mu', sigma) each get the loss -mean_B sum_N w log p(a_n);
 6. KL constraints per action dim (batch-averaged): KL_mean = KL(pi' || fixed std),
    KL_std = KL(pi' || fixed mean); penalties sum(sg(alpha) KL) and dual losses
    sum(alpha (epsilon_x - sg(KL))) for alpha_mean and alpha_std.

The duals are parameters of this module, so they are saved with it (Tonic's lived in its
updater and were lost at every checkpoint). `dual_parameters()` gives them to the dual
optimizer; `actor_network.parameters()` to the actor's. `actor_loss` returns the sum of the
terms as loss_actor, the terms themselves as metrics.
"""

import math

import torch
from torch import nn
from torch.nn import functional
from torchrl.data import Bounded

from tonic_trl.losses.actions import action_bounds, action_spec_leaf, register_action_bounds
from tonic_trl.losses.common import OffPolicyLoss
from tonic_trl.losses.reading import distribution, gaussian
from tonic_trl.losses.deterministic import DDPGLoss, _means

_LOG_SQRT_2PI = 0.5 * math.log(2 * math.pi)
_FLOAT_EPSILON = 1e-8


def gaussian_log_prob(values, loc, scale):
    """Per-dim log N(values; loc, scale)."""
    return -0.5 * ((values - loc) / scale).square() - scale.log() - _LOG_SQRT_2PI


def gaussian_kl(loc_1, scale_1, loc_2, scale_2):
    """Per-dim KL(N(loc_1, scale_1) || N(loc_2, scale_2))."""
    ratio = (scale_1 / scale_2).square()
    return 0.5 * (ratio + ((loc_1 - loc_2) / scale_2).square() - 1 - ratio.log())


def weights_and_temperature_loss(values, epsilon, temperature):
    """E-step weights softmax_N(values / temperature) [N, B] (constants) and the temperature's
    dual loss temperature (epsilon + mean_B logsumexp_N(values / temperature) - log N)."""
    tempered = values.detach() / temperature
    weights = functional.softmax(tempered, 0).detach()
    loss = temperature * (epsilon + torch.logsumexp(tempered, 0).mean() - math.log(values.shape[0]))
    return weights, loss


def kl_and_dual_losses(kl, alpha, epsilon):
    """sum(sg(alpha) KL) and sum(alpha (epsilon - sg(KL))) of a KL [..., A] averaged over the batch."""
    kl = kl.flatten(0, -2).mean(0)
    return (alpha.detach() * kl).sum(), (alpha * (epsilon - kl.detach())).sum()


class MPOLoss(OffPolicyLoss):
    """Tonic's MPO actor loss with its duals, and the ExpectedSARSA critic loss; Tonic's defaults.
    The actor: a ProbabilisticActor with a Gaussian (Normal or IndependentNormal) policy."""

    _AcceptedKeys = DDPGLoss._AcceptedKeys
    default_keys = _AcceptedKeys
    in_keys = DDPGLoss.in_keys

    def __init__(self, actor_network, qvalue_network, action_size=None, num_samples=20, epsilon=0.1,
                 epsilon_penalty=1e-3, epsilon_mean=1e-3, epsilon_std=1e-6, initial_log_temperature=1.0,
                 initial_log_alpha_mean=1.0, initial_log_alpha_std=10.0, min_log_dual=-18.0,
                 per_dim_constraining=True, action_penalization=True, target_coeff=0.005, gamma=0.99,
                 action_spec=None):
        super().__init__(actor_network, qvalue_network, 1, target_coeff, gamma)
        spec, _ = action_spec_leaf(action_spec, self.actor_network, self.tensor_keys.action)
        if action_size is None and spec is not None and spec.shape:
            action_size = spec.shape[-1]
        register_action_bounds(self, action_bounds(spec) if isinstance(spec, Bounded) else None)  # the penalty's box
        self.num_samples, self.epsilon, self.epsilon_penalty = num_samples, epsilon, epsilon_penalty
        self.epsilon_mean, self.epsilon_std, self.min_log_dual = epsilon_mean, epsilon_std, min_log_dual
        self.per_dim_constraining, self.action_penalization = per_dim_constraining, action_penalization
        self.dual_size = action_size if per_dim_constraining else 1  # None: the first batch's A
        self.initial_log_alphas = (float(initial_log_alpha_mean), float(initial_log_alpha_std))
        shape = (0 if self.dual_size is None else self.dual_size,)
        self.log_temperature = nn.Parameter(torch.tensor(float(initial_log_temperature)))
        self.log_alpha_mean = nn.Parameter(torch.full(shape, float(initial_log_alpha_mean)))
        self.log_alpha_std = nn.Parameter(torch.full(shape, float(initial_log_alpha_std)))
        self.log_penalty_temperature = nn.Parameter(torch.tensor(float(initial_log_temperature))) \
            if action_penalization else None
        self.register_load_state_dict_pre_hook(_size_duals_for_state)

    def size_duals(self, action_size):
        """Sizes the per-dim duals (alpha_mean, alpha_std) for `action_size` action dims, once:
        any other size than theirs is refused."""
        if self.dual_size is not None:
            raise ValueError(f"MPOLoss: the policy has {action_size} action dims, its duals {self.dual_size} "
                             f"(from action_size, action_spec or the actor's spec)")
        for dual, initial in zip((self.log_alpha_mean, self.log_alpha_std), self.initial_log_alphas):
            dual.data = torch.full((action_size,), initial, dtype=dual.dtype, device=dual.device)
        self.dual_size = action_size

    def dual_parameters(self):
        return [dual for dual in (self.log_temperature, self.log_alpha_mean, self.log_alpha_std,
                                  self.log_penalty_temperature) if dual is not None]

    @staticmethod
    def dual(log_value):
        return functional.softplus(log_value) + _FLOAT_EPSILON

    def values(self, outputs):
        return outputs[..., 0]

    def policy(self, tensordict, target=False):
        """(loc, scale) of pi(. | s), or of the target actor's pi'(. | s)."""
        actor = self.target_actor_network if target else self.actor_network
        policy = gaussian(distribution(actor, tensordict))
        return policy.loc, policy.scale

    def sample(self, loc, scale):
        """num_samples actions [N, B, A] from N(loc, scale) (the global generator)."""
        return loc + scale * torch.randn((self.num_samples, *loc.shape), device=loc.device)

    def target_q(self, state, actions):
        """Q'(s, a_n) [N, B] for each of the sampled actions [N, B, A]."""
        action_key = self.tensor_keys.action
        keys = [key for critic in self.target_qvalue_network for key in critic.in_keys if key != action_key]
        expanded = state.select(*keys).expand(actions.shape[:-1])
        return self.values(self.critic_outputs(expanded, actions, target=True))[0]

    def critic_loss(self, tensordict):
        """y = r + d mean_n Q'(s', a'_n), a'_n ~ pi'(. | s'); loss MSE(Q(s, a), y)."""
        next_state = tensordict.get("next")
        with torch.no_grad():
            next_values = self.target_q(next_state, self.sample(*self.policy(next_state, target=True))).mean(0)
            targets = self.reward(tensordict) + self.discount(tensordict) * next_values
        values = self.values(self.critic_outputs(tensordict))
        errors = values - targets
        return {"loss_qvalue": self.reduce(errors.square(), errors.abs, tensordict), **_means(values)}

    def actor_loss(self, tensordict):
        with torch.no_grad():
            target_loc, target_scale = self.policy(tensordict, target=True)
            if self.per_dim_constraining and target_loc.shape[-1] != self.dual_size:
                self.size_duals(target_loc.shape[-1])
            for dual in self.dual_parameters():
                dual.clamp_min_(self.min_log_dual)
            actions = self.sample(target_loc, target_scale)
            values = self.target_q(tensordict, actions)
        loc, scale = self.policy(tensordict)
        loss, metrics = self.policy_and_dual_losses(actions, values, loc, scale, target_loc, target_scale)
        return {"loss_actor": loss, **metrics}

    def policy_and_dual_losses(self, actions, values, loc, scale, target_loc, target_scale):
        """Steps 3-6 for given samples [N, B, A] and their target values [N, B]: (loss, metrics)."""
        temperature, alpha_mean, alpha_std = map(self.dual, (self.log_temperature, self.log_alpha_mean,
                                                             self.log_alpha_std))
        weights, temperature_loss = weights_and_temperature_loss(values, self.epsilon, temperature)
        metrics = {}
        if self.action_penalization:
            penalty_temperature = self.dual(self.log_penalty_temperature)
            costs = -torch.linalg.vector_norm(actions - actions.clamp(self.action_low, self.action_high), dim=-1)
            penalty_weights, penalty_loss = weights_and_temperature_loss(costs, self.epsilon_penalty,
                                                                         penalty_temperature)
            weights, temperature_loss = weights + penalty_weights, temperature_loss + penalty_loss
            metrics["penalty_temperature"] = penalty_temperature.detach()

        policy_mean_loss = -(gaussian_log_prob(actions, loc, target_scale).sum(-1) * weights).sum(0).mean()
        policy_std_loss = -(gaussian_log_prob(actions, target_loc, scale).sum(-1) * weights).sum(0).mean()
        kl_mean = gaussian_kl(target_loc, target_scale, loc, target_scale)  # [B, A]
        kl_std = gaussian_kl(target_loc, target_scale, target_loc, scale)
        if not self.per_dim_constraining:
            kl_mean, kl_std = kl_mean.sum(-1, keepdim=True), kl_std.sum(-1, keepdim=True)
        kl_mean_loss, alpha_mean_loss = kl_and_dual_losses(kl_mean, alpha_mean, self.epsilon_mean)
        kl_std_loss, alpha_std_loss = kl_and_dual_losses(kl_std, alpha_std, self.epsilon_std)

        loss = (policy_mean_loss + policy_std_loss + kl_mean_loss + kl_std_loss
                + alpha_mean_loss + alpha_std_loss + temperature_loss)
        terms = dict(policy_mean_loss=policy_mean_loss, policy_std_loss=policy_std_loss,
                     kl_mean_loss=kl_mean_loss, kl_std_loss=kl_std_loss, alpha_mean_loss=alpha_mean_loss,
                     alpha_std_loss=alpha_std_loss, temperature_loss=temperature_loss,
                     temperature=temperature, alpha_mean=alpha_mean, alpha_std=alpha_std)
        metrics.update({key: value.detach() for key, value in terms.items()})
        return loss, metrics


def _size_duals_for_state(loss, state_dict, prefix, *args):
    """Before a state is loaded into an MPOLoss whose duals are not sized yet: sizes them as the state's."""
    state = state_dict.get(prefix + "log_alpha_mean")
    if loss.per_dim_constraining and loss.dual_size is None and state is not None:
        loss.size_duals(state.shape[-1])
