"""TorchRL's `PrioritizedSampler` with its sum and min trees written in torch.

TorchRL keeps the priorities in C++ segment trees (`torchrl._torchrl.SumSegmentTreeFp32`,
...). With torch 2.13.0+cpu that extension does not load (an ABI mismatch), and the stock
sampler raises `SumSegmentTreeFp32 is not available` when built. This subclass overrides
only where the trees come from: sampling, importance weights, max-priority tracking and
the update rule are TorchRL's own code. The trees follow TorchRL's C++ layout and
semantics (a power-of-two array, leaf i at capacity + i, `scan_lower_bound` = the first
index whose prefix sum is not less than the value), vectorized over a batch of indices:
O(log N) tensor operations per call, on the device of `device=` (CPU by default).

Its `state_dict` holds the trees' leaves as tensors (not tree objects), so checkpoints
load with `torch.load(weights_only=True)`.
"""

import logging

import torch
from torchrl._extension import EXTENSION_WARNING
from torchrl.data import PrioritizedSampler as TorchRLPrioritizedSampler


class SegmentTree:
    """A binary tree over `size` leaves whose every node holds `reduce` (sum or min) of its
    two children, in one array: node p's children are 2p and 2p + 1, leaf i is capacity + i."""

    def __init__(self, size, dtype, identity, reduce, device=None):
        self.size, self.identity, self.reduce = int(size), identity, reduce
        self.capacity = 1
        while self.capacity <= self.size:  # as TorchRL's: the smallest power of two above size
            self.capacity *= 2
        self.depth = self.capacity.bit_length() - 1
        self.values = torch.full((2 * self.capacity,), identity, dtype=dtype, device=device)

    @property
    def device(self):
        return self.values.device

    def __len__(self):
        return self.size

    def __getitem__(self, index):
        if isinstance(index, int):
            return self.values[index + self.capacity].item()
        return self.values[torch.as_tensor(index, device=self.device) + self.capacity]

    def __setitem__(self, index, value):
        index = torch.as_tensor(index, dtype=torch.long, device=self.device).reshape(-1)
        value = torch.as_tensor(value, dtype=self.values.dtype, device=self.device).reshape(-1)
        value = value.expand(index.shape)
        if index.numel() > 1:  # a repeated index keeps its last value, as TorchRL's sequential loop
            unique, inverse = torch.unique(index, return_inverse=True)
            order = torch.arange(index.numel(), device=self.device)
            last = torch.full(unique.shape, -1, dtype=torch.long, device=self.device)
            index, value = unique, value[last.scatter_reduce(0, inverse, order, reduce="amax")]
        node = index + self.capacity
        self.values[node] = value
        pairs = self.values.view(-1, 2)  # row p: the children 2p and 2p + 1 of node p
        for _ in range(self.depth):  # each parent from its two final children, level by level
            node = node.bitwise_right_shift(1)
            self.values[node] = self.reduce(pairs[node], 1)

    def leaves(self):
        return self.values[self.capacity:self.capacity + self.size]

    def load(self, leaves):
        """Sets every leaf at once and rebuilds the inner nodes."""
        self.values.fill_(self.identity)
        self.leaves().copy_(leaves)
        level = self.capacity // 2
        while level >= 1:
            self.values[level:2 * level] = self.reduce(self.values[2 * level:4 * level].view(-1, 2), 1)
            level //= 2

    def query(self, start, end):
        """`reduce` over the leaves [start, end), as a Python number."""
        start, end = int(start), int(end)
        if start <= 0 and end >= self.size:
            return self.values[1].item()
        nodes, start, end = [], start + self.capacity, end + self.capacity
        while start < end:  # the nodes that tile [start, end)
            if start & 1:
                nodes.append(start)
                start += 1
            if end & 1:
                end -= 1
                nodes.append(end)
            start, end = start // 2, end // 2
        if not nodes:
            return self.identity
        return self.reduce(self.values[torch.tensor(nodes, device=self.device)], 0).item()


class SumTree(SegmentTree):
    def __init__(self, size, dtype=torch.float32, device=None):
        super().__init__(size, dtype, 0.0, torch.sum, device)

    def scan_lower_bound(self, value):
        """For each value, the first leaf whose prefix sum is not less than it (`size` where
        the value exceeds the total): one descent from the root, all values at once."""
        value = torch.as_tensor(value, dtype=self.values.dtype, device=self.device)
        flat = value.reshape(-1)
        remaining, node = flat, torch.ones(flat.numel(), dtype=torch.long, device=self.device)
        for _ in range(self.depth):
            left = self.values[node.bitwise_left_shift(1)]
            right = remaining > left
            remaining = torch.where(right, remaining - left, remaining)
            node = node.bitwise_left_shift(1) + right
        index = torch.where(flat > self.values[1], self.size, node - self.capacity)
        return index.reshape(value.shape)


class MinTree(SegmentTree):
    def __init__(self, size, dtype=torch.float32, device=None):
        super().__init__(size, dtype, float("inf"), torch.amin, device)


class _WithoutExtensionWarning(logging.Filter):
    def filter(self, record):
        return record.getMessage() != EXTENSION_WARNING


class PrioritizedSampler(TorchRLPrioritizedSampler):
    """`torchrl.data.PrioritizedSampler` (same arguments, same maths: P(i) proportional to
    (p_i + eps)^alpha, weights (p_i / min p)^-beta) whose trees are `SumTree`/`MinTree`."""

    def __init__(self, max_capacity, alpha, beta, **kwargs):
        quiet, logger = _WithoutExtensionWarning(), logging.getLogger("torchrl")
        logger.addFilter(quiet)  # TorchRL warns that its C++ trees are missing: these are not them
        try:
            super().__init__(max_capacity, alpha, beta, **kwargs)
        finally:
            logger.removeFilter(quiet)

    def _init(self):
        if self.dtype in (torch.float, torch.float32):
            dtype = torch.float32
        elif self.dtype in (torch.double, torch.float64):
            dtype = torch.float64
        else:
            raise NotImplementedError(f"dtype {self.dtype} not supported by PrioritizedSampler")
        self._sum_tree = SumTree(self._max_capacity, dtype, self._device)
        self._min_tree = MinTree(self._max_capacity, dtype, self._device)
        self._max_priority = None

    def state_dict(self):
        return {**super().state_dict(), "_sum_tree": self._sum_tree.leaves().clone(),
                "_min_tree": self._min_tree.leaves().clone()}

    def load_state_dict(self, state):
        trees = {}
        for key, tree in (("_sum_tree", self._sum_tree), ("_min_tree", self._min_tree)):
            trees[key] = type(tree)(tree.size, tree.values.dtype, tree.device)
            trees[key].load(state[key].to(tree.device))
        super().load_state_dict({**state, **trees})
