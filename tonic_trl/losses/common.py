"""The loss protocol of every agent (`ActorCriticLoss`), and the off-policy losses' base
(`OffPolicyLoss`): the target networks that TorchRL's `SoftUpdate`/`HardUpdate` find and the
Bellman target's pieces. The on-policy base is in `losses.on_policy`; how a loss reads its
networks, policies and batch entries in `losses.reading`; the action bounds in `losses.actions`.

Networks are TensorDict modules read by their `in_keys`, called on a TensorDict of their
inputs (`reading.evaluate`); a critic over a `models.Ensemble` is called on its module, which
gives every critic's output [N, *batch, K]. The loss's own keys (`set_keys`) name the batch
entries it reads itself: the action, reward, discount, terminated flag, priorities, and the
key a critic writes. A batch may have any batch shape ([B], [T, B], [B, T], a SliceSampler's
flat slices): every loss is the value of the flattened batch, and per-sample outputs (TD
errors, `reduction="none"`) keep the batch shape.
"""

import contextlib
import copy
import warnings
from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictParams
from tensordict.utils import NestedKey
from torch import nn
from torch.nn import functional
from torchrl.objectives import LossModule, ValueEstimators

from tonic_trl.losses.reading import entry, evaluate, stacked


def frozen_copy(module):
    copied = copy.deepcopy(module)  # deepcopy keeps a shared normalizer shared
    copied.requires_grad_(False)
    return copied


@contextlib.contextmanager
def no_weight_gradients(module):
    """Evaluates `module` with its parameters treated as constants (an actor loss through a critic)."""
    parameters = [parameter for parameter in module.parameters() if parameter.requires_grad]
    for parameter in parameters:
        parameter.requires_grad_(False)
    try:
        yield
    finally:
        for parameter in parameters:
            parameter.requires_grad_(True)


# TorchRL's `distance_loss` names, for the critics of every loss: rho(input, target, reduction).
DISTANCES = {"l2": functional.mse_loss, "l1": functional.l1_loss, "smooth_l1": functional.smooth_l1_loss}


def distance(errors, loss_function):
    """rho(Q - y) per sample, of the errors Q - y."""
    return DISTANCES[loss_function](errors, torch.zeros_like(errors), reduction="none")


_REDUCTIONS = ("mean", "sum", "none")


def reduce_batch(values, reduction):
    """Per-sample values [*batch] -> their mean over every batch dim ("mean"), their sum
    ("sum") or themselves ("none"), as TorchRL's `reduction`."""
    if reduction == "mean":
        return values.mean()
    return values.sum() if reduction == "sum" else values


def reduce_critics(values, reduction):
    """Per-critic, per-sample values [N, *batch] -> the sum over the critics (dim 0) of
    `reduce_batch` over the batch dims (1, ...)."""
    if reduction == "mean":
        return values.flatten(1).mean(1).sum()
    return values.sum() if reduction == "sum" else values.sum(0)


@dataclass
class TransitionKeys:
    """The batch entries an off-policy loss reads itself, by TorchRL's names (`set_keys`)."""
    action: NestedKey = "action"
    reward: NestedKey = "reward"
    discount: NestedKey = "discount"
    terminated: NestedKey = "terminated"
    done: NestedKey = "done"  # TorchRL's; not read (a truncation bootstraps)
    steps_to_next_obs: NestedKey = "steps_to_next_obs"
    priority: NestedKey = "td_error"
    priority_weight: NestedKey = "priority_weight"


class ActorCriticLoss(LossModule):
    """The protocol of every loss an agent steps: `critic_loss(td)` and `actor_loss(td)` each
    return a dict of loss_* entries and metrics, which the agent steps in its own order
    (`optimizers.step`); TorchRL's `forward(td)` returns both in one TensorDict, the metrics
    detached (summable: the actor loss gets no critic-weight gradients)."""

    def batch_entry(self, tensordict, key):
        """The batch's `key` entry; a KeyError naming the key and this loss where it has none."""
        return entry(tensordict, key, type(self).__name__)

    def evaluate(self, network, tensordict, out_key, replaced_key=None, replaced=None):
        """One of the loss's networks on the batch: `evaluate` (the fast layer calls the
        networks' flattened modules instead, `tonic_trl.fast.update`)."""
        return evaluate(network, tensordict, out_key, replaced_key, replaced)

    def critic_loss(self, tensordict):
        raise NotImplementedError

    def actor_loss(self, tensordict):
        raise NotImplementedError

    def forward(self, tensordict):
        critic = self.critic_loss(tensordict)
        actor = self.actor_loss(tensordict)
        return TensorDict({**{key: value if key.startswith("loss_") else value.detach() for key, value in critic.items()},
                           **{key: value if key.startswith("loss_") else value.detach() for key, value in actor.items()}})


class OffPolicyLoss(ActorCriticLoss):
    """An actor and critics with target copies: the base of the DDPG family, SAC and MPO.

    `qvalue_network` is one critic, a list of critics (used as given, each trained), or a
    critic over a `models.Ensemble` (one module computing several critics, [N, *batch, K]).
    One critic with `num_qvalue_nets` > 1 gets freshly initialized copies, as TorchRL's
    losses do. The targets are frozen copies; their parameters are exposed as
    `target_actor_network_params` / `target_qvalue_network_params` (the same tensors), next
    to `actor_network_params` / `qvalue_network_params`, which is what SoftUpdate steps.
    With `target_actor` / `target_qvalue` False (TorchRL's `delay_actor` / `delay_qvalue`)
    the online network stands for its target (read without gradient) and has no copy.

    The Bellman target's discount d is the batch's ("next", "discount") where it has one
    (`replays.Buffer`: gamma^k (1 - terminated)), else gamma^k (1 - ("next", "terminated"))
    with k its "steps_to_next_obs" (TorchRL's `MultiStep`) or 1. `loss_function` is TorchRL's
    rho of the critic errors ("l2", "l1", "smooth_l1"), `reduction` its "mean" / "sum" /
    "none", `priority_key` the key the TD errors go to, `use_prioritized_weights` whether a
    "priority_weight" entry weights the samples ("auto"/True: where the batch has one).
    """

    default_value_estimator = ValueEstimators.TD0

    def __init__(self, actor_network, qvalue_network, num_qvalue_nets=1, target_coeff=0.005, gamma=0.99,
                 target_actor=True, *, target_qvalue=True, loss_function="l2", reduction="mean", priority_key=None,
                 use_prioritized_weights="auto"):
        super().__init__()
        if loss_function not in DISTANCES:
            raise ValueError(f"loss_function must be one of {', '.join(DISTANCES)}, not {loss_function!r}")
        reduction = "mean" if reduction is None else reduction
        if reduction not in _REDUCTIONS:
            raise ValueError(f"reduction must be one of {', '.join(_REDUCTIONS)}, not {reduction!r}")
        self.loss_function, self.reduction = loss_function, reduction
        self.use_prioritized_weights = use_prioritized_weights
        if priority_key is not None:
            self.set_keys(priority=priority_key)
        self.actor_network = actor_network
        networks = list(qvalue_network) if isinstance(qvalue_network, (list, tuple, nn.ModuleList)) \
            else [qvalue_network]
        if len(networks) == 1 and not stacked(networks[0]) and num_qvalue_nets > 1:
            networks = _fresh_copies(networks[0], num_qvalue_nets)
        self.qvalue_network = nn.ModuleList(networks)
        self.target_coeff, self.gamma = target_coeff, gamma
        delayed = {"actor_network": target_actor, "qvalue_network": target_qvalue}
        names = [name for name, delay in delayed.items() if delay]
        for name, delay in delayed.items():  # the target modules stay out of the state_dict
            if not delay:
                self.__dict__["target_" + name] = getattr(self, name)  # read without gradient
                continue
            target = frozen_copy(getattr(self, name))
            self.__dict__["target_" + name] = target
            setattr(self, f"target_{name}_params", TensorDictParams(TensorDict.from_module(target), no_convert=True))
            self._has_update_associated[name] = True  # update_targets() is the updater
        self._online_parameters, self._target_parameters = [], []
        for name in names:
            for source, target in zip(getattr(self, name).parameters(), getattr(self, "target_" + name).parameters()):
                if source.requires_grad:
                    self._online_parameters.append(source)
                    self._target_parameters.append(target)
        self.writes_priority = True  # an agent turns it off when its replay reads no priorities
        self.__dict__["_warned_multistep"] = False

    @property
    def actor_network_params(self):
        return TensorDict.from_module(self.actor_network)

    @property
    def qvalue_network_params(self):
        return TensorDict.from_module(self.qvalue_network)

    @property
    def in_keys(self):
        """The entries forward reads from a TorchRL batch: the networks' inputs, now and at
        ("next", ...) (the action there is the actor's), the reward and the terminated flag.
        Read where present, not listed: ("next", "discount") (which then stands for the
        terminated flag and "steps_to_next_obs"), "steps_to_next_obs", "priority_weight"."""
        keys = self.tensor_keys
        observed = [*self.actor_network.in_keys, *(key for critic in self.qvalue_network for key in critic.in_keys)]
        return list(dict.fromkeys([*observed, *(("next", key) for key in observed if key != keys.action),
                                   ("next", keys.reward), ("next", keys.terminated)]))

    @property
    def out_keys(self):
        return ["loss_actor", "loss_qvalue"]

    @torch.no_grad()
    def update_targets(self):
        """target <- (1 - target_coeff) target + target_coeff online (what SoftUpdate(tau) does)."""
        for target, online in zip(self._target_parameters, self._online_parameters):
            target.lerp_(online, self.target_coeff)

    def make_value_estimator(self, value_type=None, **hyperparams):
        """TorchRL's value-estimator call, for the one estimator these losses have: TD(0)
        (r + d Q'(s', a'), n-step through the batch's discount), whose `gamma` it sets."""
        hyperparams.pop("device", None)
        others = sorted(set(hyperparams) - {"gamma"})
        if value_type not in (None, ValueEstimators.TD0) or others:
            asked = ", ".join(others) if value_type in (None, ValueEstimators.TD0) else value_type
            raise NotImplementedError(f"{type(self).__name__}'s target is TD(0) with a gamma (n-step returns come "
                                      f"from the batch's discount): {asked} is not supported")
        if "gamma" in hyperparams:
            self.gamma = float(hyperparams["gamma"])
        self.value_type = ValueEstimators.TD0
        return self

    # Reading the batch.
    def discount(self, tensordict):
        """d [*batch]: the batch's ("next", "discount"), else gamma^k (1 - ("next", "terminated")),
        k its "steps_to_next_obs" (TorchRL's MultiStep), or 1 without."""
        keys = self.tensor_keys
        discount = tensordict.get(("next", keys.discount), None)
        if discount is None:
            nonterminal = (~self.batch_entry(tensordict, ("next", keys.terminated))).to(torch.float32)
            steps = tensordict.get(keys.steps_to_next_obs, None)
            if steps is None:
                discount = self.gamma * nonterminal
            else:
                self._warn_multistep()
                discount = self.gamma ** steps.reshape(nonterminal.shape) * nonterminal
        return discount[..., 0]

    def _warn_multistep(self):
        if not self._warned_multistep:
            self.__dict__["_warned_multistep"] = True
            warnings.warn("a batch with steps_to_next_obs and no ('next', 'discount'): TorchRL's MultiStep keeps "
                          "('next', 'terminated') of a window's first step, so a window that reaches a termination "
                          "bootstraps from the terminal state; tonic_trl.losses.MultiStep (or replays.Buffer) "
                          "gives Tonic's n-step targets", stacklevel=3)

    def reward(self, tensordict):
        return self.batch_entry(tensordict, ("next", self.tensor_keys.reward))[..., 0]

    def next_state(self, tensordict):
        return self.batch_entry(tensordict, "next")

    def reduce(self, losses, td_errors, tensordict):
        """The critic loss from per-critic, per-sample losses [N, *batch]: each sample weighted
        by the batch's importance weight [*batch], if any (prioritized replay), then
        `reduce_critics` (default: the sum over critics of the batch mean). The per-sample TD
        errors [N, *batch] (their largest over the critics, [*batch]) go to the batch's
        priority entry: `td_errors` is a function giving them, called (without gradient) only
        while `writes_priority` is on; the agents turn it off when their replay has no
        priorities to update, so that nothing computes what nothing reads."""
        keys = self.tensor_keys
        if self.writes_priority:
            with torch.no_grad():
                tensordict.set(keys.priority, td_errors().max(0).values)
        weights = tensordict.get(keys.priority_weight, None) if self.use_prioritized_weights else None
        return reduce_critics(losses if weights is None else losses * weights, self.reduction)

    # The networks.
    def action(self, tensordict, target=False):
        actor = self.target_actor_network if target else self.actor_network
        return self.evaluate(actor, tensordict, self.tensor_keys.action)

    @property
    def value_key(self):
        """The key a critic writes its output to."""
        return self.tensor_keys.state_action_value

    def critic_outputs(self, tensordict, action=None, target=False, first=False):
        """Every critic's output at (s, a) (a: the batch's action unless given), [N, *batch, K];
        with first=True critic 1's alone, [1, *batch, K], with its weights as constants."""
        critics = self.target_qvalue_network if target else self.qvalue_network
        value_key, action_key = self.value_key, None if action is None else self.tensor_keys.action
        if first:
            critic = critics[0]
            if stacked(critic):
                with critic.module.member(0):
                    return self.evaluate(critic, tensordict, value_key, action_key, action)
            with no_weight_gradients(critic):
                return self.evaluate(critic, tensordict, value_key, action_key, action)[None]
        outputs = [self.evaluate(critic, tensordict, value_key, action_key, action) for critic in critics]
        outputs = [output if stacked(critic) else output[None] for critic, output in zip(critics, outputs)]
        return outputs[0] if len(outputs) == 1 else torch.cat(outputs)


def _fresh_copies(network, number):
    """`number` critics like `network`, each freshly initialized (as TorchRL's losses do)."""
    copies = [network]
    for _ in range(number - 1):
        copied = copy.deepcopy(network)
        for layer in copied.modules():
            if hasattr(layer, "reset_parameters"):
                layer.reset_parameters()
        copies.append(copied)
    return copies
