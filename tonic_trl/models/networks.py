"""Encoders, the MLP torso and the Network container.

An observation is a tensor, or with an env's `observation_keys` a dict observation: a
TensorDict under "observation" with one entry per key. The default models take its size
as an int or as {key: size} (`observation_size`); their encoders concatenate the keys in
that declared order, each normalized by its own statistics (`normalizers.PerKey`), so the
torso sees one vector of `flat_size` values.
"""

import torch
from torch import nn
from torchrl.data import Composite

from tonic_trl import normalizers


def observation_size(observation_spec, key="observation"):
    """The size of an env's observation: an int, or {key: size} in the spec's order for a
    dict observation (a Composite under "observation"); an image (uint8 [..., C, H, W],
    `envs.pixels`) has its shape (C, H, W) as its size, for the conv encoders (`models.encoders`)."""
    spec = observation_spec[key]
    if isinstance(spec, Composite):
        return {name: observation_size(spec, name) for name in spec.keys()}
    if spec.dtype == torch.uint8 and len(spec.shape) >= 3:
        return tuple(spec.shape[-3:])
    return spec.shape[-1]


def observation_keys(observation_size):
    """The declared order of a dict observation's keys (None for a plain observation)."""
    return tuple(observation_size) if isinstance(observation_size, dict) else None


class ObservationSpecError(ValueError):
    """A model given observations it cannot read (one line, printed by `train`)."""


def flat_size(observation_size):
    """The number of values an encoder gives for an observation of `observation_size`; an image
    has none (a vector model refuses it: images need a conv encoder)."""
    sizes = observation_size.values() if isinstance(observation_size, dict) else [observation_size]
    if any(isinstance(size, tuple) for size in sizes):
        raise ObservationSpecError(f"image observations {observation_size} need a conv encoder (models.encoders), "
                         "e.g. the Atari presets of tonic_trl.agents.atari")
    return sum(observation_size.values()) if isinstance(observation_size, dict) else observation_size


def MLP(in_size, sizes, activation=nn.ReLU):
    """A Linear then `activation` for every hidden size (so the activation also follows the
    last one), with PyTorch's default init, as in Tonic. The activation is always explicit:
    TorchRL's own MLP defaults to Tanh."""
    layers = []
    for size in sizes:
        layers += [nn.Linear(in_size, size), activation()]
        if isinstance(layers[-1], nn.ReLU):
            layers[-1].inplace = True  # the same values and gradients, without a new tensor per layer
        in_size = size
    return nn.Sequential(*layers)


class _SharesNormalizer(nn.Module):
    """Normalizes the observation; a dict observation's `keys` are then concatenated in that
    order (by default the order of a `normalizers.PerKey` normalizer's keys)."""

    def __init__(self, normalizer=None, keys=None):
        super().__init__()
        object.__setattr__(self, "normalizer", normalizer)  # shared, not a submodule (see package doc)
        if keys is None and isinstance(normalizer, normalizers.PerKey):
            keys = normalizer.keys
        self.keys = None if keys is None else tuple(keys)

    def encode(self, observation):
        if self.normalizer is not None:
            observation = self.normalizer(observation)
        if self.keys is None:
            return observation
        return torch.cat([observation[key] for key in self.keys], -1)

    def __deepcopy__(self, memo):
        # Copies (e.g. target networks built with deepcopy) keep the same normalizer.
        copy = type(self).__new__(type(self))
        memo[id(self)] = copy
        for key, value in self.__dict__.items():
            object.__setattr__(copy, key, value if key == "normalizer" else
                               __import__("copy").deepcopy(value, memo))
        return copy


class ObservationEncoder(_SharesNormalizer):
    def forward(self, observation):
        return self.encode(observation)


class ObservationActionEncoder(_SharesNormalizer):
    """The encoded observation with the raw action appended."""

    def forward(self, observation, action):
        return torch.cat([self.encode(observation), action], -1)


class Network(nn.Module):
    """encoder(*inputs) -> torso -> head."""

    def __init__(self, encoder, torso, head):
        super().__init__()
        self.encoder, self.torso, self.head = encoder, torso, head

    def forward(self, *inputs):
        return self.head(self.torso(self.encoder(*inputs)))
