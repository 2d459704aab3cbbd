"""Q-learning over discrete actions: double DQN (`DQNLoss`) and its decoupled form over
discretized continuous actions (`DecQNLoss`), as TorchRL `LossModule`s.

The Q network is a TensorDict module reading the observation and writing "action_value":
[*batch, n] for n actions (DQN), [*batch, D, bins] for D action dimensions (DecQN). Both read
it as per-dimension values Q_d(s, k) of shape [*batch, D, K] (DQN: D = 1, K = n), with the
joint value Q(s, a) = mean_d Q_d(s, a_d): with one dimension this is DQN's Q(s, a), so
`DQNLoss` is `DecQNLoss` with one dimension. The batch is `replays.Buffer`'s (n-step reward
and ("next", "discount") = gamma^k (1 - terminated), so a timeout bootstraps and a
termination does not) or a TorchRL replay's (`OffPolicyLoss.discount`); `OffPolicyLoss`
gives the target copy, the discount and the priorities.

TorchRL's DQNLoss was not used: its target comes from a TD0 estimator over
("next", "terminated") with gamma per step, not from the replay's n-step discount.
"""

from dataclasses import dataclass

import torch
from tensordict import TensorDict
from tensordict.utils import NestedKey

from tonic_trl.losses.common import OffPolicyLoss, TransitionKeys, distance
from tonic_trl.models.q_values import value_bins

_ACTION_SPACES = (None, "one_hot", "one-hot", "categorical")


def chosen_values(values, indices):
    """Q(s, a) = mean_d Q_d(s, a_d), for values [*batch, D, K] and indices [*batch, D]."""
    return values.gather(-1, indices[..., None])[..., 0].mean(-1)


def greedy_indices(values):
    """argmax_k Q_d(s, k) per dimension: [*batch, D, K] -> [*batch, D] (the joint argmax of a
    mean of per-dimension terms)."""
    return values.argmax(-1)


class DQNLoss(OffPolicyLoss):
    """Double DQN (van Hasselt et al., 2016, https://arxiv.org/abs/1509.06461) with n-step returns:
    a* = argmax_a Q(s', a) (online network; the target network's own argmax with `double=False`),
    y = r + d Q'(s', a*), loss = mean_batch rho(Q(s, a) - y), rho the Huber ("smooth_l1", as
    DQN's clipped error and SB3), squared ("l2") or absolute ("l1") error.

    `actor_network` is the greedy actor over the same Q network (it acts, it is not trained);
    `DQNLoss(value_network)` (or `value_network=`), TorchRL's form, reads one network as both. `update_targets()`
    copies the online weights every `target_update_interval` calls or, with None, moves the
    target by `target_coeff` (Polyak). TorchRL's SoftUpdate/HardUpdate find the target as
    `target_qvalue_network_params` too. The batch's actions are indices ([*batch] or
    [*batch, 1]) or one-hot ([*batch, n], TorchRL's QValueModule default), told apart by
    their shape (`action_space` is accepted and checked, not needed). TorchRL's keywords:
    `double_dqn` (our `double`), `delay_value` (a target network), and `OffPolicyLoss`'s."""

    @dataclass
    class _AcceptedKeys(TransitionKeys):
        action_value: NestedKey = "action_value"  # Q(s, .) over every action
        value: NestedKey = "chosen_action_value"  # TorchRL's: not read or written
        advantage: NestedKey = "advantage"  # TorchRL's: not read or written
        value_target: NestedKey = "value_target"  # TorchRL's: not read or written

    default_keys = _AcceptedKeys

    def __init__(self, actor_network=None, qvalue_network=None, gamma=0.99, loss_function="smooth_l1", double=None,
                 target_update_interval=None, target_coeff=0.005, *, value_network=None, double_dqn=None,
                 delay_value=True, action_space=None, **options):
        qvalue_network = next((network for network in (qvalue_network, value_network, actor_network)
                               if network is not None), None)  # TorchRL's one network, or ours
        if qvalue_network is None:
            raise TypeError("DQNLoss needs its Q network: DQNLoss(value_network) or DQNLoss(actor, qvalue_network)")
        actor_network = qvalue_network if actor_network is None else actor_network
        super().__init__(actor_network, qvalue_network, 1, target_coeff, gamma, target_actor=False,
                         target_qvalue=delay_value, loss_function=loss_function, **options)
        if double is not None and double_dqn is not None and double != double_dqn:
            raise ValueError("double and double_dqn name one option: give one")
        self.double = next((value for value in (double, double_dqn) if value is not None), True)
        if action_space not in _ACTION_SPACES and not hasattr(action_space, "shape"):
            raise ValueError(f"action_space must be 'one_hot', 'categorical' or a spec, not {action_space!r}")
        self.target_update_interval = target_update_interval
        self.target_updates = 0  # calls of update_targets, saved (periodic copies resume on time)

    @property
    def in_keys(self):
        keys = self.tensor_keys
        observed = [key for critic in self.qvalue_network for key in critic.in_keys]
        return list(dict.fromkeys([*observed, keys.action, *(("next", key) for key in observed),
                                   ("next", keys.reward), ("next", keys.terminated)]))

    @property
    def out_keys(self):
        return ["loss_qvalue"]

    @property
    def value_key(self):
        return self.tensor_keys.action_value

    def values(self, tensordict, target=False):
        """Q_d(s, k) [*batch, D, K] of the online (or target) network."""
        return self.critic_outputs(tensordict, target=target)[0][..., None, :]

    def indices(self, actions, values=None):
        """The batch's actions as indices [*batch, D]: DQN's action index, one dimension, from an
        index [*batch] or, given the values [*batch, 1, n] they index, [*batch, 1] or a one-hot
        [*batch, n] (for n = 1 both are index 0)."""
        if values is not None:
            if actions.shape == values.shape[:-2] + values.shape[-1:]:  # one-hot over the n actions
                return actions.argmax(-1)[..., None]
            if actions.shape == values.shape[:-1]:  # [*batch, 1]
                return actions.to(torch.int64)
        return actions.to(torch.int64)[..., None]

    def target_values(self, tensordict):
        """y = r + d Q'(s', a*), [*batch]."""
        next_state = self.next_state(tensordict)
        next_values = self.values(next_state, target=True)
        chooser = self.values(next_state) if self.double else next_values
        return self.reward(tensordict) + self.discount(tensordict) * chosen_values(next_values, greedy_indices(chooser))

    def critic_loss(self, tensordict):
        with torch.no_grad():
            targets = self.target_values(tensordict)
        values = self.values(tensordict)
        values = chosen_values(values, self.indices(self.batch_entry(tensordict, self.tensor_keys.action),
                                                    values))
        errors = values - targets
        loss = self.reduce(distance(errors, self.loss_function)[None], lambda: errors.abs()[None], tensordict)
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
            for target, online in zip(self._target_parameters, self._online_parameters):
                target.copy_(online)

    def get_extra_state(self):
        return {"target_updates": self.target_updates}

    def set_extra_state(self, state):
        self.target_updates = state["target_updates"]


class DecQNLoss(DQNLoss):
    """DecQN (Seyde et al., 2023, https://arxiv.org/abs/2210.12566): DQNLoss over D action
    dimensions of `bins` values each in [-1, 1], with Q(s, a) = mean_d Q_d(s, a_d) and the
    greedy a* taken per dimension. The batch's actions (in [-1, 1], [*batch, D]) are read as their bins."""

    def __init__(self, actor_network, qvalue_network=None, bins=3, **kwargs):
        super().__init__(actor_network, qvalue_network, **kwargs)
        self.bins = bins

    def values(self, tensordict, target=False):
        return self.critic_outputs(tensordict, target=target)[0]

    def indices(self, actions, values=None):
        return value_bins(actions, self.bins)
