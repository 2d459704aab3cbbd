"""How the losses read a batch's networks and policies: a TorchRL module called by its
in_keys (`evaluate`), a batch entry by its key (`entry`, `shaped`), and pi(. | s) of any
TorchRL actor with its log-probs, entropy and parameters."""

import torch
from tensordict import TensorDict

from tonic_trl.models.ensemble import Ensemble
from tonic_trl.models.policies import SamplingActor


def stacked(network):
    """Whether `network` is a critic over a `models.Ensemble` (several critics in one module)."""
    return isinstance(getattr(network, "module", None), Ensemble)


def evaluate(network, tensordict, out_key, replaced_key=None, replaced=None):
    """`network`'s output `out_key` for the entries of `tensordict` it reads (its in_keys),
    `replaced` standing for the entry `replaced_key` (e.g. the actor's action): the network
    called on a TensorDict of them, or a critic over a `models.Ensemble` called on its module
    ([N, *batch, K]: every critic's output, which a TensorDict of batch [*batch] cannot hold).
    A network with one out_key gives that output. A missing entry raises a KeyError naming it."""
    arguments = {key: replaced if key == replaced_key else tensordict.get(key) for key in network.in_keys}
    for key, argument in arguments.items():
        if argument is None:
            raise KeyError(f"{type(network).__name__} reads {key!r} (its in_keys), which the batch does not have")
    if stacked(network):
        return network.module(*arguments.values())
    out_keys = list(network.out_keys)
    if len(out_keys) == 1:  # its one output, whatever its name (a ValueOperator reading "act" writes "state_value")
        out_key = out_keys[0]
    return network(TensorDict(arguments, batch_size=tensordict.batch_size)).get(out_key)


def entry(tensordict, key, reader):
    """`tensordict`'s `key` entry; a KeyError naming the key where the batch has none."""
    value = tensordict.get(key)
    if value is None:
        raise KeyError(f"{reader} reads {key!r}, which the batch does not have")
    return value


def distribution(actor, tensordict):
    """pi(. | s) of a ProbabilisticActor (a stock one writes its distribution's parameters
    into the TensorDict it is given: it gets a shallow copy; tonic_trl's writes none)."""
    if isinstance(actor, SamplingActor):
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
