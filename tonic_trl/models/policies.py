"""The actors: lean subclasses of TorchRL's TensorDictModule and ProbabilisticActor.

Their `forward` does only what acting needs (no distribution object, no key plumbing:
a stock ProbabilisticActor's per-step cost dominates on-policy collection with 64x64
networks, benchmark/results/speed_offpolicy.md); the losses read them through `get_dist` or their
module, as they read any TorchRL actor.
"""

import functools
import math

import torch
from tensordict.nn import TensorDictModule
from torch import distributions
from torchrl.envs.utils import ExplorationType, exploration_type
from torchrl.modules import ProbabilisticActor

from tonic_trl import devices, seeding

_LOG_SQRT_2PI = 0.5 * math.log(2 * math.pi)


def without_grad(method):
    """`torch.no_grad()` for an acting method, entered only where gradients are on: the
    collector already acts without them, and entering the context costs more than the check
    at every env step."""
    @functools.wraps(method)
    def acting(*args, **kwargs):
        if torch.is_grad_enabled():
            with torch.no_grad():
                return method(*args, **kwargs)
        return method(*args, **kwargs)
    return acting


class DeterministicActor(TensorDictModule):
    """A TensorDictModule writing `network(*in_keys)` under its one out_key ("action")."""

    def __init__(self, network, in_keys=("observation",), out_keys=("action",)):
        super().__init__(network, in_keys=list(in_keys), out_keys=list(out_keys))

    def forward(self, tensordict, *args, **kwargs):
        return self._act(tensordict, self.module)

    def _act(self, tensordict, network):
        tensordict.set(self.out_keys[0], network(*(tensordict.get(key) for key in self.in_keys)))
        return tensordict


class TanhNormal(distributions.Distribution):
    """Tonic's squashed Gaussian: a = tanh(u), u ~ N(loc, scale), and
    log pi(a) = sum_dims [log N(u; loc, scale) - log(1 - a^2 + 1e-6)] (Tonic's correction,
    not TorchRL's TanhNormal's exact log-det). As torch's transformed distributions do, the
    last sample remembers its pre-tanh noise, so its log-prob needs no atanh."""

    arg_constraints = {}
    has_rsample = True

    def __init__(self, loc, scale):
        self.loc, self.scale = loc, scale
        self._last = None
        super().__init__(loc.shape[:-1], loc.shape[-1:], validate_args=False)

    def rsample(self, sample_shape=torch.Size()):
        noise = torch.randn((*sample_shape, *self.loc.shape), dtype=self.loc.dtype, device=self.loc.device)
        actions = torch.tanh(self.loc + self.scale * noise)
        self._last = (actions, noise)
        return actions

    def log_prob(self, actions):
        if self._last is not None and actions is self._last[0]:
            noise = self._last[1]
        else:
            noise = (torch.atanh(actions.clamp(-1 + 1e-6, 1 - 1e-6)) - self.loc) / self.scale
        log_prob = -0.5 * noise.square() - self.scale.log() - _LOG_SQRT_2PI - torch.log(1 - actions.square() + 1e-6)
        return log_prob.sum(-1)

    @property
    def deterministic_sample(self):
        return torch.tanh(self.loc)


class Normal(distributions.Normal):
    """A diagonal Gaussian over the action's dims (log-probs per dim, as torch's Normal);
    its deterministic sample is the mean. `log_prob` and `entropy` are torch's; an entropy
    taken without gradient (the on-policy losses' metric) reuses log_prob's log(scale)
    instead of taking the log of the [batch, dims] scale again."""

    def __init__(self, loc, scale):
        super().__init__(loc, scale, validate_args=False)

    def log_prob(self, value):  # torch's Normal.log_prob, term for term
        var = self.scale ** 2
        log_scale = self.__dict__["_log_scale"] = self.scale.log()
        return -((value - self.loc) ** 2) / (2 * var) - log_scale - math.log(math.sqrt(2 * math.pi))

    def entropy(self):  # torch's Normal.entropy (with gradient, its own log: the same graph as torch's)
        log_scale = None if torch.is_grad_enabled() else self.__dict__.get("_log_scale")
        return 0.5 + 0.5 * math.log(2 * math.pi) + (torch.log(self.scale) if log_scale is None else log_scale)

    @property
    def deterministic_sample(self):
        return self.loc


class Categorical(distributions.Categorical):
    """torch's Categorical over the logits' last dim; its deterministic sample is the argmax."""

    def __init__(self, logits):
        super().__init__(logits=logits, validate_args=False)

    @property
    def deterministic_sample(self):
        return self.logits.argmax(-1)


class SamplingActor(ProbabilisticActor):
    """A ProbabilisticActor over `network` (observation -> the distribution's parameters,
    named `parameter_keys`) that draws its samples from its own generator (saved in its
    state_dict). `get_dist` builds the distribution straight from the network;
    `reseed(seed)` restarts the generator; `acting(seed)` (in the subclasses) gives another
    actor over the same network with its own generator."""

    parameter_keys = ()

    def __init__(self, network, distribution_class, seed=None, in_keys=("observation",), out_keys=("action",)):
        module = TensorDictModule(network, in_keys=list(in_keys), out_keys=list(self.parameter_keys))
        super().__init__(module, in_keys=list(self.parameter_keys), out_keys=list(out_keys),
                         distribution_class=distribution_class)
        self.observation_keys, self.action_key = list(in_keys), out_keys[0]
        self.generator = seeding.generator(seed, devices.device_of(network))

    @property
    def network(self):
        return self.module[0].module

    @property
    def distribution_class(self):
        return self.module[-1].distribution_class

    def reseed(self, seed):
        """Restarts the acting noise from `seed`; returns the actor."""
        self.generator = seeding.generator(seed, devices.device_of(self.network))  # on the weights' device
        return self

    def parameters_of(self, tensordict):
        """The network's output for the observations of `tensordict`."""
        network, keys, _ = self._parts()
        return network(*(tensordict.get(key) for key in keys))

    def _parts(self):
        """(network, observation keys, distribution class), read once: the module lookups
        behind `network` and `distribution_class` cost more than the arithmetic of one
        acting step. (A deep copy copies the cache with the modules it points to.)"""
        parts = self.__dict__.get("_parts_cache")
        if parts is None:
            parts = (self.network, tuple(self.observation_keys), self.distribution_class)
            self.__dict__["_parts_cache"] = parts
        return parts

    def get_extra_state(self):
        return {"generator": self.generator.get_state()}

    def set_extra_state(self, state):
        seeding.set_generator_state(self.generator, state["generator"])


class GaussianActor(SamplingActor):
    """A SamplingActor over `Normal` or `TanhNormal` (the network gives (loc, scale)).
    Acting (`forward`): under ExplorationType.RANDOM a sample, otherwise the deterministic
    sample; only the action is written, not clipped (the env clips, the replay keeps the raw
    samples)."""

    parameter_keys = ("loc", "scale")

    def __init__(self, network, distribution_class=Normal, seed=None, in_keys=("observation",),
                 out_keys=("action",)):
        super().__init__(network, distribution_class, seed, in_keys, out_keys)

    def acting(self, seed):
        return GaussianActor(self.network, self.distribution_class, seed, self.observation_keys, [self.action_key])

    def get_dist(self, tensordict, *args, **kwargs):
        return self._parts()[2](*self.parameters_of(tensordict))

    def forward(self, tensordict, *args, **kwargs):
        return self._act(tensordict, self._parts()[0])

    @without_grad
    def _act(self, tensordict, network):
        _, keys, distribution_class = self._parts()
        loc, scale = network(*(tensordict.get(key) for key in keys))
        if exploration_type() == ExplorationType.RANDOM:
            loc = loc + scale * torch.randn(loc.shape, generator=self.generator, device=loc.device)
        tensordict.set(self.action_key, torch.tanh(loc) if distribution_class is TanhNormal else loc)
        return tensordict


class CategoricalActor(SamplingActor):
    """A SamplingActor over `Categorical` (the network gives logits [..., n]): acting writes
    an int64 index [...], under ExplorationType.RANDOM a sample, otherwise the argmax."""

    parameter_keys = ("logits",)

    def __init__(self, network, seed=None, in_keys=("observation",), out_keys=("action",)):
        super().__init__(network, Categorical, seed, in_keys, out_keys)

    def acting(self, seed):
        return CategoricalActor(self.network, seed, self.observation_keys, [self.action_key])

    def get_dist(self, tensordict, *args, **kwargs):
        return Categorical(self.parameters_of(tensordict))

    @without_grad
    def forward(self, tensordict, *args, **kwargs):
        logits = self.parameters_of(tensordict)
        if exploration_type() == ExplorationType.RANDOM:
            probabilities = torch.softmax(logits, -1).reshape(-1, logits.shape[-1])
            action = torch.multinomial(probabilities, 1, generator=self.generator).reshape(logits.shape[:-1])
        else:
            action = logits.argmax(-1)
        tensordict.set(self.action_key, action)
        return tensordict
