"""Flattened module calls: a network's forward without nn.Module's call machinery.

In on-policy collection an acting step runs a 64x64 MLP on one observation, and in an
off-policy batch the losses evaluate about 50 modules; each `nn.Module.__call__` (hook
checks, two Python frames, attribute lookups through `nn.Module.__getattr__`) costs about
as much as the arithmetic it wraps. `flattened(module)` gives a function equal to
`module(*inputs)` that runs the modules' own forwards, derived from the modules, not
written again:

- a tonic_trl or torch.nn module with children (or with another module as a plain attribute,
  e.g. an encoder's shared normalizer) runs its class's `forward` on a shallow copy of itself
  in which each child is its flattened function and each parameter and buffer a plain
  attribute (a module of another library keeps its `__call__`: its forward might keep state);
- `nn.Sequential` chains its children's flattened functions (its forward is the chain);
- torch's `nn.Linear`, `nn.Tanh` and `nn.ReLU` are the one functional call their forward makes;
- any other module without children runs its own bound `forward` (its state read live);
- in a rollout's call (`acting_call`), a method that depends on the weights alone (the
  state-independent scale of A2C's, PPO's and TRPO's head) is computed once, as the call is
  built: no optimizer steps during a rollout.

Skipping `__call__` is exact only while a module has no hooks and is not compiled, traced
or given an instance-level forward: such a module (and what it holds) is called as a
module, and so is everything while global module hooks exist. A function reads the modules
as they are when it is built (hooks, children, parameter objects, a container's plain
attributes), so the fast layer builds new ones for each rollout (`acting_call`) and each
agent update (`fast.update`): a hook added between them takes effect at the next one.
tests/test_direct.py checks the equivalence, the fallbacks, and that a broken flattening fails.
"""

import functools

import torch
from torch import nn
from torch.nn import functional
from torch.nn.modules import module as torch_module

_LEAVES = {nn.Linear: lambda module: functools.partial(functional.linear, weight=module.weight, bias=module.bias),
           nn.Tanh: lambda module: torch.tanh,
           nn.ReLU: lambda module: functools.partial(functional.relu, inplace=module.inplace)}


_KNOWN = ("tonic_trl.", "torch.nn.")


def global_hooks():
    """Whether module hooks are registered for every module (torch's global registries)."""
    return bool(torch_module._global_forward_hooks or torch_module._global_forward_pre_hooks
                or torch_module._global_backward_hooks or torch_module._global_backward_pre_hooks)


def callable_directly(module):
    """Whether calling `module` does nothing but `type(module).forward(module, ...)`."""
    return not (module._forward_hooks or module._forward_pre_hooks or module._backward_hooks
                or module._backward_pre_hooks or module._compiled_call_impl is not None
                or "forward" in vars(module) or global_hooks() or torch._C._get_tracing_state())


def flattened(module, acting=False):
    """A function equal to calling `module` (see the module docstring); with `acting`, for
    the calls of one rollout (see `acting_call`)."""
    if not callable_directly(module):
        return module
    kind = type(module)
    if kind in _LEAVES:
        return _LEAVES[kind](module)
    if kind is nn.Sequential:
        return _chain([flattened(layer, acting) for layer in module]) if len(module) else module
    held = {name: value for name, value in vars(module).items()
            if isinstance(value, nn.Module) and name != "_modules"}
    if not module._modules and not held:
        return module.forward
    if not kind.__module__.startswith(_KNOWN):
        return module
    copy = object.__new__(kind)  # the class's own forward and methods, reading plain attributes
    copy.__dict__.update(vars(module))
    copy.__dict__.update((name, value) for name, value in (*module._parameters.items(), *module._buffers.items())
                         if value is not None)
    copy.__dict__.update((name, flattened(child, acting)) for name, child in (*module._modules.items(), *held.items())
                         if child is not None)
    if acting:
        copy.__dict__.update(_rollout_constants(module))
    return kind.forward.__get__(copy)


def _rollout_constants(module):
    """{method name: a function returning its value}, for the methods of `module` that depend
    on its weights alone: computed once, as a rollout's call is built, since no optimizer
    steps during a rollout (the state-independent scale of A2C's, PPO's and TRPO's head)."""
    from tonic_trl.models.heads import DetachedScaleGaussianPolicyHead
    if type(module) is not DetachedScaleGaussianPolicyHead:
        return {}
    with torch.no_grad():
        scale = module.scale()
    return {"scale": lambda: scale}


def _chain(steps):
    if len(steps) == 1:
        return steps[0]
    first, rest = steps[0], tuple(steps[1:])

    def call(*inputs):
        output = first(*inputs)
        for step in rest:
            output = step(output)
        return output
    return call


# Acting: the collector's calls of a policy during one rollout.
def acting_call(module):
    """A function equal to `module(tensordict)` for one rollout: tonic_trl's DeterministicActor
    and Samplers acting through their flattened network, an exploration (or another
    wrapper in `WRAPPERS`) acting through its policy's acting call; any other module, or one
    with hooks or a forward of its own, is itself."""
    from tonic_trl.explorations import NoActionNoise
    from tonic_trl.models.policies import DeterministicActor, Sampler
    if not callable_directly(module):
        return module
    forward = type(module).forward
    if forward in (DeterministicActor.forward, Sampler.forward):  # both `self._act(tensordict, self.module)`
        return functools.partial(module._act, network=flattened(module.module, acting=True))
    if forward is NoActionNoise.forward or forward in WRAPPERS:
        inner = acting_call(module.policy)
        return module if inner is module.policy else functools.partial(module._act, policy=inner)
    return module


WRAPPERS = set()  # forwards of the form `self._act(tensordict, self.policy)` (the trainer's check adds its own)
