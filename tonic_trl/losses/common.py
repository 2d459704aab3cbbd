"""What the losses share: reading any TorchRL module, the loss protocol of every agent
(`ActorCriticLoss`), the target networks that TorchRL's `SoftUpdate`/`HardUpdate` find and
the Bellman target's pieces (`OffPolicyLoss`), and the on-policy critic and policy reading
(`OnPolicyLoss`).

Networks are TensorDict modules read by their `in_keys`, called on a TensorDict of their
inputs (`evaluate`); a critic over a `models.Ensemble` is called on its module, which gives
every critic's output [N, *batch, K]. The loss's own keys
(`set_keys`) name the batch entries it reads itself: the action, reward, discount,
terminated flag, priorities, and the key a critic writes. A batch may have any batch
shape ([B], [T, B], [B, T], a SliceSampler's flat slices): every loss is the value of the
flattened batch, and per-sample outputs (TD errors, `reduction="none"`) keep the batch shape.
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
from torchrl.data import Bounded, Composite
from torchrl.objectives import A2CLoss, LossModule, ValueEstimators
from torchrl.objectives.utils import dispatch_value_estimator

from tonic_trl.models.ensemble import Ensemble
from tonic_trl.models.policies import GaussianActor


def stacked(network):
    """Whether `network` is a critic over a `models.Ensemble` (several critics in one module)."""
    return isinstance(getattr(network, "module", None), Ensemble)


def evaluate(network, tensordict, out_key, replaced_key=None, replaced=None):
    """`network`'s output `out_key` for the entries of `tensordict` it reads (its in_keys),
    `replaced` standing for the entry `replaced_key` (e.g. the actor's action): the network
    called on a TensorDict of them, or a critic over a `models.Ensemble` called on its module
    ([N, *batch, K]: every critic's output, which a TensorDict of batch [*batch] cannot hold).
    A missing entry raises a KeyError naming it."""
    arguments = {key: replaced if key == replaced_key else tensordict.get(key) for key in network.in_keys}
    for key, argument in arguments.items():
        if argument is None:
            raise KeyError(f"{type(network).__name__} reads {key!r} (its in_keys), which the batch does not have")
    if stacked(network):
        return network.module(*arguments.values())
    return network(TensorDict(arguments, batch_size=tensordict.batch_size)).get(out_key)


def entry(tensordict, key, reader):
    """`tensordict`'s `key` entry; a KeyError naming the key where the batch has none."""
    value = tensordict.get(key)
    if value is None:
        raise KeyError(f"{reader} reads {key!r}, which the batch does not have")
    return value


def distribution(actor, tensordict):
    """pi(. | s) of a ProbabilisticActor (a stock one writes its distribution's parameters
    into the TensorDict it is given: it gets a shallow copy)."""
    if isinstance(actor, GaussianActor):
        return actor.get_dist(tensordict)
    return actor.get_dist(tensordict.select(*actor.in_keys))


def gaussian(distribution):
    """The diagonal Gaussian under a policy's distribution (Independent, tanh-transformed)."""
    while not isinstance(distribution, torch.distributions.Normal):
        if not hasattr(distribution, "base_dist"):
            raise TypeError(f"expected a Gaussian policy (Normal, IndependentNormal, TanhNormal), "
                            f"got {type(distribution).__name__}")
        distribution = distribution.base_dist
    return distribution


_DISCRETE = (torch.distributions.Categorical, torch.distributions.OneHotCategorical)


def categorical(distribution):
    """Whether a policy's distribution is over discrete actions: a Categorical (an index per
    sample) or a one-hot one (TorchRL's OneHotCategorical, torch's)."""
    return isinstance(distribution, _DISCRETE)


def categorical_class(distribution_class):
    """Whether an actor's `distribution_class` is one of `categorical`'s."""
    return isinstance(distribution_class, type) and issubclass(distribution_class, _DISCRETE)


def log_prob(distribution, actions):
    """log pi(a | s), one per sample: summed over the action dims where the distribution gives
    them one by one (torch's Normal), as given where it sums them itself (IndependentNormal,
    TanhNormal, the categoricals). An index action with a trailing dim of 1 loses it (torch's
    Categorical would broadcast it against the batch)."""
    if categorical(distribution):
        if actions.dim() > len(distribution.batch_shape) + len(distribution.event_shape):
            actions = actions.squeeze(-1)
        return distribution.log_prob(actions)
    value = distribution.log_prob(actions)
    return value.sum(-1) if value.dim() == actions.dim() else value


def shaped(value, shape, key, summed=False):
    """The batch's entry `key` in `shape`: as it is, with TorchRL's trailing dim of 1 ([..., 1])
    taken off or put on, or, `summed`, summed over a last dim of its own (a log-prob per action
    dim, as a collector writes torch's Normal's); any other shape is refused."""
    if value.shape == shape:
        return value
    if value.dim() == len(shape) + 1 and value.shape[:-1] == shape:
        if value.shape[-1] == 1:
            return value.squeeze(-1)
        if summed:
            return value.sum(-1)
    elif len(shape) == value.dim() + 1 and shape[-1] == 1 and shape[:-1] == value.shape:
        return value.unsqueeze(-1)
    raise ValueError(f"the batch's {key!r} has shape {tuple(value.shape)}: expected {tuple(shape)}"
                     f"{' (one per sample) or that with a last dim of one per action dim' if summed else ''}")


def entropy(distribution):
    """The policy's entropy: a categorical's, or the per-dim entropy of the Gaussian under it."""
    return distribution.entropy() if categorical(distribution) else gaussian(distribution).entropy()


def policy_parameters(distribution):
    """The entries that rebuild pi(. | s) later (TRPO's KL to the collecting policy):
    {"logits"} of a categorical, {"loc", "scale"} of the Gaussian under any other."""
    if categorical(distribution):
        return {"logits": distribution.logits}
    normal = gaussian(distribution)
    return {"loc": normal.loc, "scale": normal.scale}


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


def action_spec_leaf(action_spec=None, actor=None, action_key="action"):
    """(the action's spec, the dims of the Composite holding it): from `action_spec`, else
    the actor's `spec` (TorchRL's `Actor(spec=...)`); (None, 0) where neither has one."""
    spec = action_spec if action_spec is not None else getattr(actor, "spec", None)
    if isinstance(spec, Composite):
        return (spec[action_key], spec.ndim) if action_key in spec.keys(True) else (None, 0)
    return spec, 0


def action_bounds(action_spec=None, bounds=None, actor=None, action_key="action"):
    """(low, high) of the actions: `bounds`, else `action_spec` (TorchRL's: a Bounded spec, or
    a Composite holding one at `action_key`), else the actor's `spec` where it is Bounded;
    None where none is given (Tonic's stack: [-1, 1])."""
    if bounds is not None and action_spec is not None:
        raise ValueError("give the action bounds as bounds or as action_spec, not both")
    if bounds is not None:
        low, high = bounds
        return low, high
    spec, _ = action_spec_leaf(action_spec, actor, action_key)
    if isinstance(spec, Bounded):
        return spec.space.low, spec.space.high
    if action_spec is not None:
        raise ValueError(f"action_spec must be a Bounded spec (or a Composite holding one at {action_key!r}), "
                         f"not {type(spec).__name__}")
    return None


def register_action_bounds(loss, bounds):
    """`loss.action_low` / `loss.action_high`: `bounds` (from `action_bounds`), else Tonic's [-1, 1].
    Tensors become buffers, so they move with the loss; they are not saved (they come from the spec)."""
    low, high = (-1.0, 1.0) if bounds is None else bounds
    for name, value in (("action_low", low), ("action_high", high)):
        if isinstance(value, torch.Tensor):
            loss.register_buffer(name, value.detach().clone().to(torch.float32), persistent=False)
        else:
            setattr(loss, name, float(value))


def action_size(action_spec=None, actor=None, action_key="action"):
    """The number of action entries per sample from the action's spec (see `action_spec_leaf`), or None."""
    spec, container_dims = action_spec_leaf(action_spec, actor, action_key)
    return None if spec is None else spec.shape[container_dims:].numel()


_DISTANCES = {"l2": lambda errors: errors.square(), "l1": lambda errors: errors.abs(),
              "smooth_l1": lambda errors: functional.smooth_l1_loss(errors, torch.zeros_like(errors),
                                                                    reduction="none")}


def distance(errors, loss_function):
    """rho(Q - y) per sample: TorchRL's `distance_loss` functions ("l2", "l1", "smooth_l1") of the errors."""
    return _DISTANCES[loss_function](errors)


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
        if loss_function not in _DISTANCES:
            raise ValueError(f"loss_function must be one of {', '.join(_DISTANCES)}, not {loss_function!r}")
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


_VALUE_REGRESSIONS = {"l2": functional.mse_loss, "l1": functional.l1_loss, "smooth_l1": functional.smooth_l1_loss}
_BATCH_REDUCTIONS = {"mean": torch.mean, "sum": torch.sum}


def value_regression(values, returns, distance=functional.mse_loss, reduction="mean"):
    """Tonic's VRegression, mean((V(s) - G)^2); TorchRL's other distances (`_VALUE_REGRESSIONS`)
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
    class _AcceptedKeys:
        action: NestedKey = "action"
        advantage: NestedKey = "advantage"
        sample_log_prob: NestedKey = "action_log_prob"
        value: NestedKey = "state_value"
        value_target: NestedKey = "value_target"
        reward: NestedKey = "reward"
        done: NestedKey = "done"
        terminated: NestedKey = "terminated"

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
        if loss_critic_type not in _VALUE_REGRESSIONS:
            raise ValueError(f"loss_critic_type must be one of {sorted(_VALUE_REGRESSIONS)}, not {loss_critic_type!r}")
        self.loss_critic_type, self._distance = loss_critic_type, _VALUE_REGRESSIONS[loss_critic_type]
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
