"""The on-policy losses' base (`OnPolicyLoss`, A2C's, PPO's and TRPO's) and its pieces:
Tonic's value regression, the approximate KL and the standardized advantages."""

from dataclasses import dataclass

import torch
from tensordict.utils import NestedKey
from torch.nn import functional
from torchrl.objectives import A2CLoss, ValueEstimators
from torchrl.objectives.utils import dispatch_value_estimator

from tonic_trl.losses.common import DISTANCES, ActorCriticLoss
from tonic_trl.losses.reading import categorical, distribution, entropy, gaussian, log_prob, shaped

_BATCH_REDUCTIONS = {"mean": torch.mean, "sum": torch.sum}


def value_regression(values, returns, distance=functional.mse_loss, reduction="mean"):
    """Tonic's VRegression, mean((V(s) - G)^2); TorchRL's other distances (`common.DISTANCES`)
    and the sum over the batch on request."""
    return distance(values, returns, reduction=reduction)


def approximate_kl(old_log_prob, log_prob):
    """mean(log pi_old(a|s) - log pi(a|s)): KL(pi_old || pi) estimated on the segment's actions."""
    return (old_log_prob - log_prob.detach()).mean()


def standardized(advantage):
    """(A - mean A) / max(std A, float32 resolution), over the whole batch: what TorchRL's
    `normalize_advantage` does to a batch of more than one sample."""
    if advantage.numel() <= 1:
        return advantage
    return (advantage - advantage.mean()) / advantage.std().clamp_min(torch.finfo(torch.float).resolution)


def _next(key):
    return ("next", *key) if isinstance(key, tuple) else ("next", key)


class OnPolicyLoss(ActorCriticLoss):
    """An actor and its state-value critic trained on a segment: the base of A2C's, PPO's and
    TRPO's losses, which differ only in `actor_loss`.

    `actor_network` is a ProbabilisticActor over a Gaussian (torch's Normal, IndependentNormal
    or TanhNormal, read through `get_dist`) or a categorical (Categorical with index actions,
    OneHotCategorical with one-hot ones); `critic_network` is a TensorDict module (e.g. a
    ValueOperator) writing V(s) [..., 1]. The batch, of any batch shape, holds the actions,
    their advantages A, the lambda-returns G and log pi_old(a|s), one per sample, or one per
    action dim as a collector writes torch's Normal's (summed over the dims, as the policy's
    are); `record_old_policy` writes it, or a TorchRL collector does. Every mean is over the
    whole batch, so a [T, B] batch gives the loss of the flattened one.

    `critic_loss(td)`: Tonic's VRegression, loss_critic = critic_coeff mean((V(s) - G)^2), and
    "v", the mean V(s); `values(td)` is V(s), which the returns bootstrap from. `actor_loss(td)`:
    the subclass's loss_objective, minus `entropy_coeff` times the mean entropy (0, as in Tonic).
    Log-probs are summed over the action dims; the metrics' entropy and std are those of the
    Gaussian under the policy, averaged over dims and batch as Tonic's torch code does (a
    categorical's entropy is averaged over the batch; it has no std).

    TorchRL's keywords: `entropy_bonus` (False: no entropy term), `critic_coeff` (None: 1),
    `loss_critic_type` ("l2", Tonic's; "l1", "smooth_l1"), `normalize_advantage` (standardize A
    in each batch, as TorchRL's ClipPPOLoss), `reduction` ("mean"; "sum" sums the loss_* terms
    over the batch, the metrics stay means). Keys as TorchRL's A2CLoss (`set_keys`); the action
    and log-prob keys are read from a ProbabilisticActor's, as TorchRL does.
    `make_value_estimator(...)` builds one of TorchRL's estimators (GAE by default) as
    TorchRL's A2CLoss does; `forward` then computes a batch's missing advantage and value target
    with it (the agents compute Tonic's in `replays.Segment`).
    """

    @dataclass
    class _AcceptedKeys(A2CLoss._AcceptedKeys):  # TorchRL's, with the log-prob key named
        sample_log_prob: NestedKey = "action_log_prob"

    default_keys = _AcceptedKeys
    default_value_estimator = ValueEstimators.GAE
    SUPPORTED_VALUE_ESTIMATORS = A2CLoss.SUPPORTED_VALUE_ESTIMATORS
    functional = False  # the networks are called as they are, without functional copies of their parameters

    def __init__(self, actor_network, critic_network, entropy_coeff=0.0, *, entropy_bonus=True, critic_coeff=None,
                 loss_critic_type="l2", normalize_advantage=False, reduction=None):
        super().__init__()
        self.actor_network, self.critic_network = actor_network, critic_network
        self.entropy_bonus = bool(entropy_bonus)
        self.entropy_coeff = float(entropy_coeff or 0.0) if entropy_bonus else 0.0
        self.critic_coeff = 1.0 if critic_coeff is None else float(critic_coeff)
        if loss_critic_type not in DISTANCES:
            raise ValueError(f"loss_critic_type must be one of {sorted(DISTANCES)}, not {loss_critic_type!r}")
        self.loss_critic_type, self._distance = loss_critic_type, DISTANCES[loss_critic_type]
        self.normalize_advantage = bool(normalize_advantage)
        self.reduction = "mean" if reduction is None else reduction
        if self.reduction not in _BATCH_REDUCTIONS:
            raise ValueError(f"reduction must be 'mean' or 'sum', not {reduction!r} (the agents step scalar losses)")
        self._reduce = _BATCH_REDUCTIONS[self.reduction]
        sample_keys = getattr(actor_network, "dist_sample_keys", ())
        log_prob_keys = getattr(actor_network, "log_prob_keys", ())
        if len(sample_keys) == 1 and len(log_prob_keys) == 1:  # as TorchRL's losses read a ProbabilisticActor's
            self.set_keys(action=sample_keys[0], sample_log_prob=log_prob_keys[0])

    @property
    def in_keys(self):
        """What `forward` reads: the networks' inputs, the action and log pi_old(a|s), and A and G,
        or, with a value estimator, what it reads to compute them."""
        keys = self.tensor_keys
        read = [*self.actor_network.in_keys, *self.critic_network.in_keys, keys.action, keys.sample_log_prob]
        if self._value_estimator is None:
            read += [keys.advantage, keys.value_target]
        else:
            read += [_next(key) for key in (*self.critic_network.in_keys, keys.reward, keys.done, keys.terminated)]
        return list(dict.fromkeys(read))

    @property
    def out_keys(self):
        return ["loss_critic", "loss_objective"]

    def make_value_estimator(self, value_type=None, **hyperparams):
        """One of TorchRL's value estimators (`SUPPORTED_VALUE_ESTIMATORS`, TorchRL's A2CLoss's;
        GAE by default, with TorchRL's default hyperparameters), reading this loss's keys;
        `forward` computes a batch's missing advantage and value target with it."""
        value_type, hyperparams = self._prepare_value_estimator_kwargs(value_type, **hyperparams)
        if value_type is not None:
            hyperparams.setdefault("device", self._default_device)
            keys = self.tensor_keys
            dispatch_value_estimator(self, value_type, supported=self.SUPPORTED_VALUE_ESTIMATORS, tensor_keys={
                name: getattr(keys, name) for name in ("advantage", "value", "value_target", "reward", "done",
                                                       "terminated", "sample_log_prob")}, **hyperparams)
        return self

    def forward(self, tensordict):
        if self._value_estimator is not None and tensordict.get(self.tensor_keys.advantage, None) is None:
            tensordict = tensordict.clone(False)  # the caller's batch is left as it was
            with torch.no_grad():  # A and G are constants of the losses
                self._value_estimator(tensordict)
        return super().forward(tensordict)

    # The critic.
    def values(self, tensordict):
        """V(s) [..., 1] for the states of `tensordict`."""
        return self.evaluate(self.critic_network, tensordict, self.tensor_keys.value)

    def critic_loss(self, tensordict):
        values, key = self.values(tensordict), self.tensor_keys.value_target
        returns = shaped(self.batch_entry(tensordict, key), values.shape, key)
        loss = value_regression(values, returns, self._distance, self.reduction)
        return {"loss_critic": loss if self.critic_coeff == 1 else self.critic_coeff * loss,
                "v": values.detach().mean()}

    # The policy.
    @torch.no_grad()
    def record_old_policy(self, tensordict):
        """Writes into the collected `tensordict` what `actor_loss` will need of the collecting
        policy pi_old: log pi_old(a|s), one per sample. Returns pi_old(. | s)."""
        keys = self.tensor_keys
        policy = distribution(self.actor_network, tensordict)
        tensordict.set(keys.sample_log_prob, log_prob(policy, self.batch_entry(tensordict, keys.action)))
        return policy

    def log_probs(self, tensordict):
        """(pi(. | s), log pi(a|s), log pi_old(a|s)), the log-probs one per sample."""
        keys = self.tensor_keys
        policy = distribution(self.actor_network, tensordict)
        new = log_prob(policy, self.batch_entry(tensordict, keys.action))
        old = shaped(self.batch_entry(tensordict, keys.sample_log_prob), new.shape, keys.sample_log_prob, summed=True)
        return policy, new, old

    def advantages(self, tensordict, shape):
        """A, one per sample (`shape`), standardized with `normalize_advantage`."""
        key = self.tensor_keys.advantage
        advantage = shaped(self.batch_entry(tensordict, key), shape, key)
        return standardized(advantage) if self.normalize_advantage else advantage

    def with_entropy_bonus(self, objective, policy):
        """objective - entropy_coeff * mean entropy of pi (no term at Tonic's 0)."""
        return objective if self.entropy_coeff == 0 else objective - self.entropy_coeff * self._reduce(entropy(policy))

    def with_metrics(self, objective, policy, log_prob, old_log_prob, **metrics):
        """The actor loss's dict: loss_objective (with the entropy bonus), the approximate KL, the
        entropy and, for a Gaussian, the mean std."""
        std = {} if categorical(policy) else {"std": gaussian(policy).stddev.mean().detach()}
        with torch.no_grad():  # (models.Normal then reuses log_prob's log(scale))
            mean_entropy = entropy(policy).mean()
        return {"loss_objective": self.with_entropy_bonus(objective, policy),
                "kl": approximate_kl(old_log_prob, log_prob), "entropy": mean_entropy, **std, **metrics}
