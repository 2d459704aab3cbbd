"""Output heads (Tonic §1.1). Each takes the torso's features and its output size at build time."""

import math

import torch
from torch import nn
from torch.nn import functional


class ValueHead(nn.Module):
    """A value of shape [..., 1] (TorchRL's convention for state(-action) values)."""

    def __init__(self, in_size):
        super().__init__()
        self.linear = nn.Linear(in_size, 1)

    def forward(self, features):
        return self.linear(features)


# Tonic's support of the distributional critics (D4PG, TD4), "for the control suite with 0.99
# discount" (returns <= 100).
VMIN, VMAX, ATOMS = -150.0, 150.0, 51


def support(vmin=VMIN, vmax=VMAX, num_atoms=ATOMS):
    """The fixed support of a categorical critic: linspace(vmin, vmax, num_atoms)."""
    return torch.linspace(vmin, vmax, num_atoms)


class DistributionalValueHead(nn.Module):
    """Logits of a categorical over the fixed support linspace(vmin, vmax, num_atoms)."""

    def __init__(self, in_size, vmin=VMIN, vmax=VMAX, num_atoms=ATOMS):
        super().__init__()
        self.linear = nn.Linear(in_size, num_atoms)
        self.register_buffer("support", support(vmin, vmax, num_atoms))

    def forward(self, features):
        return self.linear(features)


class DeterministicPolicyHead(nn.Module):
    """Actions tanh(Linear(features)) in [-1, 1]."""

    def __init__(self, in_size, action_size):
        super().__init__()
        self.linear = nn.Linear(in_size, action_size)

    def forward(self, features):
        return torch.tanh(self.linear(features))


class GaussianPolicyHead(nn.Module):
    """loc = loc_activation(Linear) (None: the Linear itself), scale = softplus(Linear) clamped
    to [1e-4, 1] (MPO, SAC)."""

    def __init__(self, in_size, action_size, loc_activation=torch.tanh, min_scale=1e-4, max_scale=1.0):
        super().__init__()
        self.loc_layer, self.scale_layer = nn.Linear(in_size, action_size), nn.Linear(in_size, action_size)
        self.loc_activation, self.min_scale, self.max_scale = loc_activation, min_scale, max_scale

    def forward(self, features):
        loc = self.loc_layer(features)
        if self.loc_activation is not None:
            loc = self.loc_activation(loc)
        scale = functional.softplus(self.scale_layer(features)).clamp(self.min_scale, self.max_scale)
        return loc, scale


class DetachedScaleGaussianPolicyHead(nn.Module):
    """loc = tanh(Linear); a state-independent scale softplus(log_scale) + 1e-8 in [1e-4, 1],
    starting at softplus(0) = 0.69 (A2C, PPO, TRPO)."""

    def __init__(self, in_size, action_size, log_scale_init=0.0, min_scale=1e-4, max_scale=1.0):
        super().__init__()
        self.loc_layer = nn.Linear(in_size, action_size)
        self.log_scale = nn.Parameter(torch.full((action_size,), float(log_scale_init)))
        self.min_scale, self.max_scale = min_scale, max_scale

    def forward(self, features):
        return self.with_scale(torch.tanh(self.loc_layer(features)))

    def with_scale(self, loc):
        """(loc, the scale expanded to loc's shape): the outputs for a loc."""
        return loc, self.scale().expand_as(loc)

    def scale(self):
        """The scale [action_size]."""
        return (functional.softplus(self.log_scale) + 1e-8).clamp(self.min_scale, self.max_scale)


class CategoricalPolicyHead(nn.Module):
    """The logits [..., n] of a categorical policy over n actions (A2C, PPO, TRPO on a discrete spec)."""

    def __init__(self, in_size, action_count):
        super().__init__()
        self.linear = nn.Linear(in_size, action_count)

    def forward(self, features):
        return self.linear(features)


class QValueHead(nn.Module):
    """Action values of shape [..., *shape]: [..., n] for n actions (DQN), [..., D, bins] for
    D action dimensions of `bins` values each (DecQN)."""

    def __init__(self, in_size, shape):
        super().__init__()
        self.shape = tuple(shape)
        self.linear = nn.Linear(in_size, math.prod(self.shape))

    def forward(self, features):
        return self.linear(features).unflatten(-1, self.shape)
