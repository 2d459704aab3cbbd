"""Observation normalization with Tonic's semantics (TorchRL's ObservationNorm/VecNorm differ).

Statistics are exact and cumulative (no decay), recorded from the acted-on
observations and merged only by `update()`, which agents call at the end of
each update phase: the normalization stays fixed during collection and during
each update. Before the first update it is the identity.
"""

import torch
from torch import nn


class MeanStd(nn.Module):
    """(x - mean) / std with std >= `min_std`; everything, counts included, lives in buffers.

    Accumulators are float64 (Tonic's were float32), so long runs don't lose precision.
    `cache()` lets an update phase normalize all its batches' observations at once."""

    def __init__(self, mean=0.0, std=1.0, clip=None, shape=None, min_std=1e-2):
        super().__init__()
        self.initial_mean, self.initial_std = float(mean), float(std)
        self.clip, self.min_std = clip, min_std
        self._cached = ()  # a _Cached per tensor given to cache()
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
        cached = self._cached_view(values) if self._cached else None
        return cached if cached is not None else self._normalize(values)

    def _normalize(self, values):
        normalized = (values - self.mean) / self.std
        return normalized if self.clip is None else normalized.clamp(-self.clip, self.clip)

    @torch.no_grad()
    def cache(self, *tensors):
        """Normalizes `tensors` now. Until the statistics or a tensor change, a call on one of
        them or on a contiguous slice of whole rows of one (a batch of an update phase, which
        the actor and the critics all read) is a view of that result, not a new computation."""
        trailing = self.mean.shape
        self._cached = tuple(_Cached(tensor, self._normalize(tensor), self.mean, self.std) for tensor in tensors
                             if tensor.is_contiguous() and tensor.shape[tensor.dim() - len(trailing):] == trailing)

    def _cached_view(self, values):
        if values.requires_grad or not values.is_contiguous():
            return None
        for cached in self._cached:
            view = cached.view(values, self.mean, self.std)
            if view is not None:
                return view
        return None

    @torch.no_grad()
    def record(self, values):
        values = values.reshape(-1, *self.mean.shape).to(torch.float64)
        self.new_sum += values.sum(0)
        self.new_sum_square += values.square().sum(0)
        self.new_count += values.shape[0]

    @torch.no_grad()
    def update(self):
        self._cached = ()
        if self.new_count == 0:
            return
        total = self.count + self.new_count
        mean = (self.count * self.mean.double() + self.new_sum) / total
        self.mean_square.copy_((self.count * self.mean_square + self.new_sum_square) / total)
        variance = (self.mean_square - mean.square()).clamp(min=0)
        self.mean.copy_(mean)
        self.std.copy_(variance.sqrt().clamp(min=self.min_std))
        self.count.copy_(total)
        self.new_sum.zero_(), self.new_sum_square.zero_(), self.new_count.zero_()

    def unnormalize(self, values):
        return values * self.std + self.mean


class _Cached:
    """A tensor and its normalization, valid while neither of them nor the statistics changed."""

    def __init__(self, tensor, normalized, mean, std):
        self.tensor, self.normalized, self.mean, self.std = tensor, normalized, mean, std
        self.root = tensor if tensor._base is None else tensor._base
        self.start, self.end, self.row = tensor.storage_offset(), tensor.storage_offset() + tensor.numel(), mean.numel()
        self.versions = self._versions()

    def _versions(self):
        return self.tensor._version, self.normalized._version, self.mean._version, self.std._version

    def view(self, values, mean, std):
        """The normalization of `values` (contiguous) if it is whole rows of the tensor, else None."""
        offset = values.storage_offset()
        if not ((values._base if values._base is not None else values) is self.root and mean is self.mean
                and std is self.std and values.dtype == self.tensor.dtype and self.start <= offset
                and offset + values.numel() <= self.end and (offset - self.start) % self.row == 0
                and values.shape[values.dim() - mean.dim():] == mean.shape and self._versions() == self.versions):
            return None
        return self.normalized.as_strided(values.shape, values.stride(), offset - self.start)
