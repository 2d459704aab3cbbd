"""Encoders, the MLP torso and the Network container."""

import torch
from torch import nn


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
    def __init__(self, normalizer=None):
        super().__init__()
        object.__setattr__(self, "normalizer", normalizer)  # shared, not a submodule (see package doc)

    def normalize(self, observation):
        return observation if self.normalizer is None else self.normalizer(observation)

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
        return self.normalize(observation)


class ObservationActionEncoder(_SharesNormalizer):
    """The normalized observation with the raw action appended."""

    def forward(self, observation, action):
        return torch.cat([self.normalize(observation), action], -1)


class Network(nn.Module):
    """encoder(*inputs) -> torso -> head."""

    def __init__(self, encoder, torso, head):
        super().__init__()
        self.encoder, self.torso, self.head = encoder, torso, head

    def forward(self, *inputs):
        return self.head(self.torso(self.encoder(*inputs)))
