"""Our own networks called directly: their forward without nn.Module's call machinery.

In on-policy collection an acting step runs a 64x64 MLP on one observation, and each
nn.Module call (hook checks, two Python frames, the attribute lookups of the weights) costs
about as much as the arithmetic it wraps (benchmark/results/speed_ppo.md). `direct(network)`
gives a function equivalent to `network(*inputs)` that runs the same torch calls in the
same order: the containers whose forward is known (`Network`, a plain `ObservationEncoder`
or `ObservationActionEncoder`, `nn.Sequential`, the heads over one Linear, an `Ensemble`'s
stacked network, the on-policy Gaussian head's loc layer) are flattened, `nn.Linear` /
`nn.Tanh` / `nn.ReLU` become the functional call their forward makes, and any other module
is called through its own forward.

The off-policy losses call their networks this way inside an update phase
(`OffPolicyLoss.direct_calls`, built at each phase's start), where a batch evaluates about
50 modules.

Skipping a module's `__call__` is exact only while it has no hooks (and is not compiled,
traced or given an instance-level forward): a module that has any is called as a module,
and so is everything while global module hooks exist. The function reads the modules as
they are when it is built (hooks, parts, parameter objects), so it is built again for each
rollout (`GaussianActor.rollout_call`) and each update phase: a hook added between them takes
effect at the next one. The hook checks read torch's private hook registries (`_forward_hooks`, ...):
this module is the one place that does; tests/test_direct.py checks the equivalence and
the fallbacks.
"""

import functools

import torch
from torch import nn
from torch.nn import functional
from torch.nn.modules import module as torch_module

from tonic_trl.models.ensemble import Ensemble
from tonic_trl.models.heads import (DeterministicPolicyHead, DetachedScaleGaussianPolicyHead, DistributionalValueHead,
                                    ValueHead)
from tonic_trl.models.networks import Network, ObservationActionEncoder, ObservationEncoder


def global_hooks():
    """Whether module hooks are registered for every module (torch's global registries)."""
    return bool(torch_module._global_forward_hooks or torch_module._global_forward_pre_hooks
                or torch_module._global_backward_hooks or torch_module._global_backward_pre_hooks)


def callable_directly(module):
    """Whether calling `module` does nothing but `type(module).forward(module, ...)`."""
    return not (module._forward_hooks or module._forward_pre_hooks or module._backward_hooks
                or module._backward_pre_hooks or module._compiled_call_impl is not None
                or "forward" in vars(module) or global_hooks() or torch._C._get_tracing_state())


def rollout_call_around(module, policy, act):
    """The rollout call of a module whose forward is `act(tensordict, policy)` around its
    `policy` (an exploration, the trainer's check): `act` with the policy's own
    `rollout_call()` (see `LeanCollector`), or the module itself where the policy has none or
    the module has hooks."""
    inner = getattr(policy, "rollout_call", None)
    if inner is None or not callable_directly(module):
        return module
    return functools.partial(act, policy=inner())


def direct(network):
    """A function equivalent to calling `network` (see the module docstring)."""
    steps = _steps(network)
    if len(steps) == 1:
        return steps[0]
    first, rest = steps[0], tuple(steps[1:])

    def call(*inputs):
        output = first(*inputs)
        for step in rest:
            output = step(output)
        return output
    return call


def _identity(value):
    return value


def _steps(module):
    """The calls that `module(...)` makes, in order (the first takes the inputs, each next one
    the previous output)."""
    if not callable_directly(module):
        return [module]
    kind = type(module)
    if kind is Network:
        return _steps(module.encoder) + _steps(module.torso) + _steps(module.head)
    if kind is ObservationEncoder and module.keys is None:  # a dict observation's concatenation stays a call
        return [_identity] if module.normalizer is None else _steps(module.normalizer)
    if kind is nn.Sequential:
        return [step for layer in module for step in _steps(layer)] if len(module) else [module]
    if kind is ObservationActionEncoder and module.keys is None:
        encode = _identity if module.normalizer is None else direct(module.normalizer)
        return [lambda observation, action: torch.cat([encode(observation), action], -1)]
    if kind is Ensemble:
        return [functools.partial(module.evaluate, direct(module.network))]
    if kind in (ValueHead, DistributionalValueHead):
        return _steps(module.linear)
    if kind is DeterministicPolicyHead:
        return _steps(module.linear) + [torch.tanh]
    if kind is DetachedScaleGaussianPolicyHead:
        return _steps(module.loc_layer) + [torch.tanh, module.with_scale]
    if kind is nn.Linear:
        return [functools.partial(functional.linear, weight=module.weight, bias=module.bias)]
    if kind is nn.Tanh:
        return [torch.tanh]
    if kind is nn.ReLU:
        return [functools.partial(functional.relu, inplace=module.inplace)]
    return [module.forward]
