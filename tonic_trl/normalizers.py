"""Observation normalization with Tonic's semantics (TorchRL's ObservationNorm/VecNorm differ).

Statistics are exact and cumulative (no decay), recorded from the acted-on
observations and merged only by `update()`, which agents call at the end of
each update phase: the normalization stays fixed during collection and during
each update. Before the first update it is the identity. A dict observation gets one
`MeanStd` per key (`PerKey`).
"""

import torch
from torch import nn


class MeanStd(nn.Module):
    """(x - mean) / std with std >= `min_std`; everything, counts included, lives in buffers.

    Accumulators are float64 (Tonic's were float32), so long runs don't lose precision."""

    def __init__(self, mean=0.0, std=1.0, clip=None, shape=None, min_std=1e-2):
        super().__init__()
        self.initial_mean, self.initial_std = float(mean), float(std)
        self.clip, self.min_std = clip, min_std
        if shape is not None:
            self.initialize(shape)

    def initialize(self, shape):
        shape = torch.Size([shape] if isinstance(shape, int) else shape)
        self.register_buffer("mean", torch.full(shape, self.initial_mean))
        self.register_buffer("std", torch.full(shape, self.initial_std))
        self.register_buffer("mean_square", torch.full(shape, self.initial_mean ** 2 + self.initial_std ** 2,
                                                       dtype=torch.float64))
        self.register_buffer("count", torch.zeros((), dtype=torch.float64))
        self.register_buffer("new_sum", torch.zeros(shape, dtype=torch.float64))
        self.register_buffer("new_sum_square", torch.zeros(shape, dtype=torch.float64))
        self.register_buffer("new_count", torch.zeros((), dtype=torch.float64))

    def forward(self, values):
        normalized = (values - self.mean) / self.std
        if self.clip is not None:
            normalized = normalized.clamp(-self.clip, self.clip)
        return normalized

    @torch.no_grad()
    def record(self, values):
        values = values.reshape(-1, *self.mean.shape).to(torch.float64)
        self.new_sum += values.sum(0)
        self.new_sum_square += values.square().sum(0)
        self.new_count += values.shape[0]

    @torch.no_grad()
    def update(self):
        """Merges the recorded values; without any, nothing changes (decided on the device:
        no host read of the count)."""
        recorded = self.new_count > 0
        total = self.count + self.new_count
        mean = torch.where(recorded, (self.count * self.mean.double() + self.new_sum) / total, self.mean.double())
        self.mean_square.copy_(torch.where(recorded, (self.count * self.mean_square + self.new_sum_square) / total,
                                           self.mean_square))
        variance = (self.mean_square - mean.square()).clamp(min=0)
        self.mean.copy_(mean)
        self.std.copy_(torch.where(recorded, variance.sqrt().clamp(min=self.min_std), self.std))
        self.count.copy_(total)
        self.new_sum.zero_(), self.new_sum_square.zero_(), self.new_count.zero_()


class PerKey(nn.Module):
    """One normalizer per entry of a dict observation (a TensorDict), each with its own statistics.

    `record(observation)` records each key's values in that key's normalizer, `update()`
    updates them all, and `normalizer(observation)` gives {key: normalized values}; the
    encoders (`models.ObservationEncoder`) concatenate them in their declared order (by
    default `keys`, the order given here). Its state_dict holds one entry per key, e.g.
    "position.mean"."""

    def __init__(self, normalizers):
        super().__init__()
        for key, normalizer in normalizers.items():
            self.add_module(key, normalizer)
        self.keys = tuple(normalizers)

    def forward(self, observation):
        return {key: normalizer(observation.get(key)) for key, normalizer in self.named_children()}

    @torch.no_grad()
    def record(self, observation):
        for key in self.keys:
            self.get_submodule(key).record(observation.get(key))

    @torch.no_grad()
    def update(self):
        for key in self.keys:
            self.get_submodule(key).update()


def mean_std(observation_size, **kwargs):
    """The default models' normalizer: a `MeanStd` for an observation of `observation_size`
    values, or for a dict observation ({key: size}, see `models.observation_size`) a `PerKey`
    of one `MeanStd` per key."""
    if isinstance(observation_size, dict):
        return PerKey({key: MeanStd(shape=size, **kwargs) for key, size in observation_size.items()})
    return MeanStd(shape=observation_size, **kwargs)
