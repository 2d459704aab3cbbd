"""A2C's and PPO's losses: Tonic's StochasticPolicyGradient and ClippedRatio updaters, each with
Tonic's VRegression critic, as TorchRL `LossModule`s (`OnPolicyLoss` says what they share).

TorchRL's A2CLoss/ClipPPOLoss would need entropy_coeff=0 and loss_critic_type="l2" to match,
and would still differ in the rows of the table in `tonic_trl.losses`; these are the few
lines of Tonic's maths.
"""

import torch

from tonic_trl.losses.on_policy import OnPolicyLoss


def policy_gradient_objective(log_prob, advantage, reduce=torch.mean):
    """-mean(A log pi(a|s)) (or, `reduce`, minus the sum): minus the score-function estimate of
    the return's gradient."""
    return -reduce(advantage * log_prob)


def clipped_ratio_objective(ratio, advantage, ratio_clip, reduce=torch.mean):
    """-mean(min(r A, clip(r, 1 - ratio_clip, 1 + ratio_clip) A)) (or, `reduce`, minus the sum):
    PPO's pessimistic surrogate."""
    return -reduce(torch.min(advantage * ratio, advantage * ratio.clamp(1 - ratio_clip, 1 + ratio_clip)))


def clip_fraction(ratio, ratio_clip):
    """The fraction of ratios outside [1 - ratio_clip, 1 + ratio_clip]."""
    return ((ratio > 1 + ratio_clip) | (ratio < 1 - ratio_clip)).float().mean()


class StochasticPolicyGradientLoss(OnPolicyLoss):
    """A2C: actor loss_objective = -mean(A log pi(a|s)), with the approximate KL, entropy and std."""

    def actor_loss(self, tensordict):
        policy, log_prob, old_log_prob = self.log_probs(tensordict)
        objective = policy_gradient_objective(log_prob, self.advantages(tensordict, log_prob.shape), self._reduce)
        return self.with_metrics(objective, policy, log_prob, old_log_prob)


class ClippedRatioLoss(OnPolicyLoss):
    """PPO: actor loss_objective = -mean(min(r A, clip(r, 1 - ratio_clip, 1 + ratio_clip) A)) with
    r = pi(a|s) / pi_old(a|s). Also reports the clip fraction and "stop": whether the approximate
    KL (of this evaluation, before the step) is above `kl_threshold`, after which Tonic's PPO
    stops training the actor for the segment. `clip_epsilon` is TorchRL's name of `ratio_clip`;
    the other keywords are `OnPolicyLoss`'s."""

    def __init__(self, actor_network, critic_network, ratio_clip=0.2, kl_threshold=0.015, entropy_coeff=0.0, *,
                 clip_epsilon=None, **options):
        super().__init__(actor_network, critic_network, entropy_coeff, **options)
        if clip_epsilon is not None:
            if not isinstance(clip_epsilon, (int, float)):
                raise ValueError(f"clip_epsilon must be a number (a symmetric clip), not {clip_epsilon!r}")
            if ratio_clip != 0.2 and ratio_clip != clip_epsilon:
                raise ValueError(f"ratio_clip={ratio_clip} and clip_epsilon={clip_epsilon} are the same setting: "
                                 f"give one")
            ratio_clip = clip_epsilon
        self.ratio_clip, self.kl_threshold = ratio_clip, kl_threshold

    @property
    def clip_epsilon(self):
        return self.ratio_clip

    def actor_loss(self, tensordict):
        policy, log_prob, old_log_prob = self.log_probs(tensordict)
        ratio = torch.exp(log_prob - old_log_prob)
        objective = clipped_ratio_objective(ratio, self.advantages(tensordict, log_prob.shape), self.ratio_clip,
                                            self._reduce)
        output = self.with_metrics(objective, policy, log_prob, old_log_prob,
                                   clip_fraction=clip_fraction(ratio, self.ratio_clip))
        output["stop"] = (output["kl"] > self.kl_threshold).float()
        return output
