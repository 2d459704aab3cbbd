"""N networks of one architecture evaluated as one (twin critics), by batched matmuls.

Every `nn.Linear` of the networks becomes one `StackedLinear` holding the N weights
stacked, so a forward pass costs one `baddbmm` per layer for all members, and one
optimizer step covers them all. Each member keeps its own initial values (Tonic's twin
critics are initialized independently). Timings against separate networks and `torch.vmap`
are in benchmark/results/speed_offpolicy.md.
"""

import contextlib
import copy

import torch
from torch import nn
from torchrl.modules import ValueOperator


class StackedLinear(nn.Module):
    """N linear layers: weight [N, in, out] (transposed, for baddbmm), bias [N, 1, out].

    Input [B, in] (shared by the members) or [N, B, in]; output [N, B, out]."""

    def __init__(self, linears):
        super().__init__()
        self.weight = nn.Parameter(torch.stack([linear.weight.detach().t() for linear in linears]).clone())
        self.bias = nn.Parameter(torch.stack([linear.bias.detach()[None] for linear in linears]).clone())
        self.member, self.detach = None, False  # set by Ensemble.member()

    def forward(self, inputs):
        weight, bias = self.weight, self.bias
        if self.member is not None:
            if weight.shape[0] > 1:  # (a stack of one is that member already)
                weight, bias = weight[self.member:self.member + 1], bias[self.member:self.member + 1]
            if self.detach:
                weight, bias = weight.detach(), bias.detach()
        if inputs.dim() == 2:
            inputs = inputs.expand(weight.shape[0], *inputs.shape)
        return torch.baddbmm(bias, inputs, weight)


class Ensemble(nn.Module):
    """`networks` (same architecture; Linear layers with bias and element-wise modules in
    between) as one module: `ensemble(*inputs)` -> [N, *batch, out] for inputs [*batch, d]
    (or a dict observation: a TensorDict of batch [*batch]) shared by the members.
    `with ensemble.member(i):` evaluates member i alone ([1, ...]), with its parameters
    detached by default (an actor loss through a critic)."""

    def __init__(self, networks):
        super().__init__()
        networks = list(networks)
        self.size = len(networks)
        self.network = copy.deepcopy(networks[0])  # deepcopy keeps a shared normalizer shared
        members = [dict(network.named_modules()) for network in networks]
        for name, module in list(self.network.named_modules()):
            if isinstance(module, nn.Linear):
                if module.bias is None:
                    raise ValueError(f"Ensemble needs Linear layers with a bias ({name})")
                parent, _, child = name.rpartition(".")
                setattr(self.network.get_submodule(parent) if parent else self.network, child,
                        StackedLinear([modules[name] for modules in members]))
        stacked = {id(parameter) for module in self.network.modules() if isinstance(module, StackedLinear)
                   for parameter in module.parameters()}
        others = [name for name, parameter in self.network.named_parameters() if id(parameter) not in stacked]
        if others:
            raise ValueError(f"Ensemble only stacks Linear layers, not {', '.join(others)}")
        self._stacked = [module for module in self.network.modules() if isinstance(module, StackedLinear)]

    def forward(self, *inputs):
        network, first = self.network, inputs[0]
        tensor = isinstance(first, torch.Tensor)  # else a dict observation: a TensorDict of batch [*batch]
        if tensor and first.dim() == 2:  # [B, d]: no reshaping needed
            return network(*inputs)
        batch = first.shape[:-1] if tensor else first.batch_size
        if len(batch) == 1:
            return network(*inputs)
        outputs = network(*(value.reshape(-1, value.shape[-1]) if isinstance(value, torch.Tensor)
                            else value.reshape(-1) for value in inputs))
        return outputs.reshape(outputs.shape[0], *batch, outputs.shape[-1])

    @contextlib.contextmanager
    def member(self, index, detach=True):
        self._select(index, detach)
        try:
            yield self
        finally:
            self._select(None, False)

    def _select(self, index, detach):
        for module in self._stacked:  # plain attributes: nn.Module.__setattr__ is slow
            object.__setattr__(module, "member", index)
            object.__setattr__(module, "detach", detach)


class EnsembleValue(ValueOperator):
    """A ValueOperator over an `Ensemble` of critics. Its module gives every critic's output
    [N, *batch, K] (what the losses read); called on a TensorDict of batch [*batch], which
    cannot hold that, it writes them as [*batch, N, K]."""

    def forward(self, tensordict, *args, **kwargs):
        outputs = self.module(*(tensordict.get(key) for key in self.in_keys))
        tensordict.set(self.out_keys[0], outputs.movedim(0, -2))
        return tensordict
