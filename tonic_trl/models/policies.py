"""The actors, subclasses of TorchRL's TensorDictModule and ProbabilisticActor, and the
samplers the agents act with.

`GaussianActor` and `CategoricalActor` are ProbabilisticActors with TorchRL's own forward (it
writes the distribution's parameters, the action, and its log-prob when asked); the losses read
them through `get_dist`, as they read any TorchRL actor. An agent acts through `actor.acting(seed)`:
a `Sampler`, a TensorDictModule over the same network that writes the action only, drawn from its
own generator, so that a run's actions depend on its seed alone and resume exactly.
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
    """torch's diagonal Gaussian over the action's dims (log-probs per dim), without argument
    validation; its deterministic sample is the mean."""

    def __init__(self, loc, scale):
        super().__init__(loc, scale, validate_args=False)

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
    """A ProbabilisticActor over `network` (observation -> the distribution's parameters, named
    `parameter_keys`), with TorchRL's forward. `get_dist` builds the distribution straight from
    the network (the parameters are not written into the TensorDict); `acting(seed)` gives the
    policy to act with (`sampler_class`, over the same network)."""

    parameter_keys = ()
    sampler_class = None

    def __init__(self, network, distribution_class, in_keys=("observation",), out_keys=("action",),
                 return_log_prob=False):
        module = TensorDictModule(network, in_keys=list(in_keys), out_keys=list(self.parameter_keys))
        super().__init__(module, in_keys=list(self.parameter_keys), out_keys=list(out_keys),
                         distribution_class=distribution_class, return_log_prob=return_log_prob)
        self.observation_keys, self.action_key = list(in_keys), out_keys[0]

    @property
    def network(self):
        return self.module[0].module

    @property
    def distribution_class(self):
        return self.module[-1].distribution_class

    def get_dist(self, tensordict, *args, **kwargs):
        parameters = self.network(*(tensordict.get(key) for key in self.observation_keys))
        return self.distribution_class(*(parameters if isinstance(parameters, tuple) else (parameters,)))

    def acting(self, seed):
        """A `sampler_class` over this actor's network, drawing from a generator seeded with `seed`."""
        return self.sampler_class(self.network, self.distribution_class, seed, self.observation_keys,
                                  [self.action_key])


class Sampler(TensorDictModule):
    """The policy an agent acts with: `network`'s distribution sampled under
    ExplorationType.RANDOM, from its own generator (saved in its state_dict), and its
    deterministic sample otherwise. It writes the action only, not clipped (the env clips, the
    replay keeps the raw samples); it is no ProbabilisticActor, since it writes neither the
    parameters nor a log-prob. `reseed(seed)` restarts the generator."""

    def __init__(self, network, distribution_class, seed=None, in_keys=("observation",), out_keys=("action",)):
        super().__init__(network, in_keys=list(in_keys), out_keys=list(out_keys))
        self.distribution_class = distribution_class
        self.generator = seeding.generator(seed, devices.device_of(network))

    def reseed(self, seed):
        """Restarts the acting noise from `seed`; returns the sampler."""
        self.generator = seeding.generator(seed, devices.device_of(self.module))  # on the weights' device
        return self

    def forward(self, tensordict, *args, **kwargs):
        return self._act(tensordict, self.module)

    @without_grad
    def _act(self, tensordict, network):
        parameters = network(*(tensordict.get(key) for key in self.in_keys))
        random = exploration_type() == ExplorationType.RANDOM
        tensordict.set(self.out_keys[0], self.sample(parameters, random))
        return tensordict

    def get_extra_state(self):
        return {"generator": self.generator.get_state()}

    def set_extra_state(self, state):
        seeding.set_generator_state(self.generator, state["generator"])


class GaussianSampler(Sampler):
    """Samples Normal or TanhNormal from (loc, scale): loc + scale * noise (then tanh)."""

    def sample(self, parameters, random):
        loc, scale = parameters
        if random:
            loc = loc + scale * torch.randn(loc.shape, generator=self.generator, device=loc.device)
        return torch.tanh(loc) if self.distribution_class is TanhNormal else loc


class CategoricalSampler(Sampler):
    """Samples a Categorical from its logits [..., n]: an int64 index [...], the argmax when not random."""

    def sample(self, logits, random):
        if not random:
            return logits.argmax(-1)
        probabilities = torch.softmax(logits, -1).reshape(-1, logits.shape[-1])
        return torch.multinomial(probabilities, 1, generator=self.generator).reshape(logits.shape[:-1])


class GaussianActor(SamplingActor):
    """A SamplingActor over `Normal` or `TanhNormal` (the network gives (loc, scale))."""

    parameter_keys = ("loc", "scale")
    sampler_class = GaussianSampler

    def __init__(self, network, distribution_class=Normal, in_keys=("observation",), out_keys=("action",),
                 return_log_prob=False):
        super().__init__(network, distribution_class, in_keys, out_keys, return_log_prob)


class CategoricalActor(SamplingActor):
    """A SamplingActor over `Categorical` (the network gives logits [..., n]; actions are int64 indices)."""

    parameter_keys = ("logits",)
    sampler_class = CategoricalSampler

    def __init__(self, network, in_keys=("observation",), out_keys=("action",), return_log_prob=False):
        super().__init__(network, Categorical, in_keys, out_keys, return_log_prob)
