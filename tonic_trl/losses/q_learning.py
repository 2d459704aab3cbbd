"""Q-learning over discrete actions: double DQN (`DQNLoss`) and its decoupled form over
discretized continuous actions (`DecQNLoss`), as TorchRL `LossModule`s.

The Q network is a TensorDict module reading the observation and writing "action_value":
[B, n] for n actions (DQN), [B, D, bins] for D action dimensions (DecQN). Both read it as
per-dimension values Q_d(s, k) of shape [B, D, K] (DQN: D = 1, K = n), with the joint value
Q(s, a) = mean_d Q_d(s, a_d): with one dimension this is DQN's Q(s, a), so `DQNLoss` is
`DecQNLoss` with one dimension. The batch is `replays.Buffer`'s (n-step reward and
("next", "discount") = gamma^k (1 - terminated), so a timeout bootstraps and a termination
does not); `OffPolicyLoss` gives the target copy, the discount and the priorities.

TorchRL's DQNLoss was not used: its target comes from a TD0 estimator over
("next", "terminated") with gamma per step, not from the replay's n-step discount.
"""

from dataclasses import dataclass

import torch
from tensordict import TensorDict
from tensordict.utils import NestedKey
from torch.nn import functional

from tonic_trl.losses.common import OffPolicyLoss
from tonic_trl.losses.deterministic import DDPGLoss
from tonic_trl.models.q_values import value_bins

_ELEMENT_LOSSES = {"l2": lambda errors: errors.square(),
                   "smooth_l1": lambda errors: functional.smooth_l1_loss(errors, torch.zeros_like(errors),
                                                                         reduction="none")}


def chosen_values(values, indices):
    """Q(s, a) = mean_d Q_d(s, a_d), for values [B, D, K] and indices [B, D]."""
    return values.gather(-1, indices[..., None])[..., 0].mean(-1)


def greedy_indices(values):
    """argmax_k Q_d(s, k) per dimension: [B, D, K] -> [B, D] (the joint argmax of a mean of
    per-dimension terms)."""
    return values.argmax(-1)


class DQNLoss(OffPolicyLoss):
    """Double DQN (van Hasselt et al., 2016, https://arxiv.org/abs/1509.06461) with n-step returns:
    a* = argmax_a Q(s', a) (online network; the target network's own argmax with `double=False`),
    y = r + d Q'(s', a*), loss = mean_B rho(Q(s, a) - y), rho the Huber ("smooth_l1", as
    DQN's clipped error and SB3) or squared ("l2") error.

    `actor_network` is the greedy actor over the same Q network (it acts, it is not trained);
    `update_targets()` copies the online weights every `target_update_interval` calls or, with
    None, moves the target by `target_coeff` (Polyak). TorchRL's SoftUpdate/HardUpdate find
    the target as `target_qvalue_network_params` too."""

    @dataclass
    class _AcceptedKeys(DDPGLoss._AcceptedKeys):
        state_action_value: NestedKey = "action_value"  # Q(s, .) over every action, TorchRL's DQN key

    default_keys = _AcceptedKeys

    def __init__(self, actor_network, qvalue_network, gamma=0.99, loss_function="smooth_l1", double=True,
                 target_update_interval=None, target_coeff=0.005):
        super().__init__(actor_network, qvalue_network, 1, target_coeff, gamma, target_actor=False)
        if loss_function not in _ELEMENT_LOSSES:
            raise ValueError(f"loss_function must be one of {', '.join(_ELEMENT_LOSSES)}, not {loss_function!r}")
        self.loss_function, self.double = loss_function, double
        self.target_update_interval = target_update_interval
        self.target_updates = 0  # calls of update_targets, saved (periodic copies resume on time)

    @property
    def in_keys(self):
        keys = self.tensor_keys
        observed = [key for critic in self.qvalue_network for key in critic.in_keys]
        return list(dict.fromkeys([*observed, keys.action, *(("next", key) for key in observed),
                                   ("next", keys.reward), ("next", keys.discount)]))

    @property
    def out_keys(self):
        return ["loss_qvalue"]

    def values(self, tensordict, target=False):
        """Q_d(s, k) [B, D, K] of the online (or target) network."""
        return self.critic_outputs(tensordict, target=target)[0][..., None, :]

    def indices(self, actions):
        """The batch's actions as indices [B, D]: DQN's action index, one dimension."""
        return actions.to(torch.int64)[..., None]

    def target_values(self, tensordict):
        """y = r + d Q'(s', a*), [B]."""
        next_state = tensordict.get("next")
        next_values = self.values(next_state, target=True)
        chooser = self.values(next_state) if self.double else next_values
        return self.reward(tensordict) + self.discount(tensordict) * chosen_values(next_values, greedy_indices(chooser))

    def critic_loss(self, tensordict):
        with torch.no_grad():
            targets = self.target_values(tensordict)
        values = chosen_values(self.values(tensordict), self.indices(tensordict.get(self.tensor_keys.action)))
        errors = values - targets
        loss = self.reduce(_ELEMENT_LOSSES[self.loss_function](errors)[None], lambda: errors.abs()[None], tensordict)
        return {"loss_qvalue": loss, "q": values.detach().mean()}

    def actor_loss(self, tensordict):
        return {}

    def forward(self, tensordict):
        return TensorDict({key: value if key.startswith("loss_") else value.detach()
                           for key, value in self.critic_loss(tensordict).items()})

    @torch.no_grad()
    def update_targets(self):
        self.target_updates += 1
        if self.target_update_interval is None:
            return super().update_targets()
        if self.target_updates % self.target_update_interval == 0:
            torch._foreach_copy_(self._target_parameters, self._online_parameters)

    def get_extra_state(self):
        return {"target_updates": self.target_updates}

    def set_extra_state(self, state):
        self.target_updates = state["target_updates"]


class DecQNLoss(DQNLoss):
    """DecQN (Seyde et al., 2023, https://arxiv.org/abs/2210.12566): DQNLoss over D action
    dimensions of `bins` values each in [-1, 1], with Q(s, a) = mean_d Q_d(s, a_d) and the
    greedy a* taken per dimension. The batch's actions (in [-1, 1]) are read as their bins."""

    def __init__(self, actor_network, qvalue_network, bins=3, **kwargs):
        super().__init__(actor_network, qvalue_network, **kwargs)
        self.bins = bins

    def values(self, tensordict, target=False):
        return self.critic_outputs(tensordict, target=target)[0]

    def indices(self, actions):
        return value_bins(actions, self.bins)
