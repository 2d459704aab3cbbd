"""D4PG's and TD4's losses: DDPG and TD3 with categorical (C51) critics (Tonic §1.4, §1.6).

A critic outputs logits [..., K] over a fixed support z (default `models.heads.support()`,
Tonic's linspace(-150, 150, 51)). The target distribution puts the target critic's probabilities on the shifted
atoms r + d z and projects them back onto z (`categorical_projection`); the critics
minimize the cross-entropy to it, and the actor maximizes the expected value of critic 1.
With twin critics (TD4), each sample takes its target distribution from the target
critic whose expected value is lower, and both online critics are trained on that one.
TorchRL has no continuous-action categorical loss (its C51 projection is inline in
DistributionalDQNLoss), so these are written here. They take DDPGLoss's / TD3Loss's keywords,
except `loss_function` (the critics minimize a cross-entropy).
"""

import torch
from torch.nn import functional

from tonic_trl.losses.deterministic import DDPGLoss, TD3Loss, _means
from tonic_trl.models import heads


def categorical_projection(atoms, probabilities, support):
    """Projects probabilities [..., K] placed on `atoms` [..., K] onto a uniform `support` [S].

    Atoms are clipped into [support[0], support[-1]]; each one gives its probability to
    the support points around it, z_i getting p * max(0, 1 - |atom - z_i| / spacing) (the
    C51 / Acme l2 projection). Computed as two scatter-adds: O(K), not O(K * S)."""
    vmin, vmax, size = support[0], support[-1], support.shape[-1]
    positions = ((atoms.clamp(vmin, vmax) - vmin) * ((size - 1) / (vmax - vmin))).clamp(0, size - 1)
    lower = positions.floor()
    upper_weight = positions - lower
    lower = lower.long()
    upper = (lower + 1).clamp(max=size - 1)
    projected = probabilities.new_zeros(*probabilities.shape[:-1], size)
    projected.scatter_add_(-1, lower, probabilities * (1 - upper_weight))
    return projected.scatter_add_(-1, upper, probabilities * upper_weight)


class _Categorical:
    """The pieces of a DDPG-family loss that change with categorical critics."""

    def _set_support(self, support):
        if self.loss_function != "l2":
            raise ValueError(f"{type(self).__name__}'s critics minimize a cross-entropy: loss_function does not apply")
        support = heads.support() if support is None else torch.as_tensor(support)
        self.register_buffer("support", support.detach().clone().to(torch.float32))

    def values(self, outputs):
        """Expected values [N, *batch] of the critics' logits [N, *batch, K]."""
        return (functional.softmax(outputs, -1) * self.support).sum(-1)

    def projected_target(self, tensordict, probabilities):
        """The target critic's probabilities at (s', a') [*batch, K] placed on r + d z, projected onto z."""
        atoms = self.reward(tensordict)[..., None] + self.discount(tensordict)[..., None] * self.support
        return categorical_projection(atoms, probabilities, self.support)

    def next_probabilities(self, tensordict):
        """The target critics' probabilities at (s', a'), [N, *batch, K]."""
        next_state = self.next_state(tensordict)
        return functional.softmax(self.critic_outputs(next_state, self.next_action(next_state), target=True), -1)

    def critic_loss(self, tensordict):
        """Sum over critics of the batch-mean cross-entropy to the projected target (`reduce`)."""
        with torch.no_grad():
            targets = self.target_distribution(tensordict)
        outputs = self.critic_outputs(tensordict)
        cross_entropy = -(targets * functional.log_softmax(outputs, -1)).sum(-1)  # [N, *batch]
        return {"loss_qvalue": self.reduce(cross_entropy, cross_entropy.detach, tensordict),
                **_means(self.values(outputs))}


class D4PGLoss(_Categorical, DDPGLoss):
    """DDPG with a categorical critic: cross-entropy to the projection of r + d z under the
    target critic's probabilities; the actor maximizes the expected value."""

    def __init__(self, actor_network, qvalue_network=None, num_qvalue_nets=1, target_coeff=0.005, gamma=0.99,
                 support=None, **options):
        super().__init__(actor_network, qvalue_network, num_qvalue_nets, target_coeff, gamma, **options)
        self._set_support(support)

    def target_distribution(self, tensordict):
        """Proj(r + d z; p'(s', mu'(s'))), one per critic [N, *batch, K]."""
        return torch.stack([self.projected_target(tensordict, probabilities)
                            for probabilities in self.next_probabilities(tensordict)])


class TD4Loss(_Categorical, TD3Loss):
    """TD3 with twin categorical critics (Tonic's TD4): target policy smoothing as TD3; for
    each sample the target distribution of the target critic with the lower mean, on
    which both online critics are trained; the actor uses critic 1."""

    def __init__(self, actor_network, qvalue_network=None, num_qvalue_nets=2, target_coeff=0.005, gamma=0.99,
                 target_action_noise=0.2, target_action_noise_clip=0.5, support=None, **options):
        super().__init__(actor_network, qvalue_network, num_qvalue_nets, target_coeff, gamma,
                         target_action_noise, target_action_noise_clip, **options)
        self._set_support(support)

    def target_distribution(self, tensordict):
        """Proj(r + d z; p'_j(s', a')) with j = argmin_i E_p'_i[z] per sample (ties: critic 1), [*batch, K]."""
        probabilities = self.next_probabilities(tensordict)  # [N, *batch, K]
        lowest = (probabilities * self.support).sum(-1).argmin(0)  # [*batch]
        chosen = probabilities.gather(0, lowest[None, ..., None].expand(1, *probabilities.shape[1:]))[0]
        return self.projected_target(tensordict, chosen)
