"""Tonic's off-policy replay: a ring buffer with in-place n-step returns (Tonic §6.1).

Transitions live in a TorchRL `LazyTensorStorage` laid out as Tonic's arrays,
[size // W rows, W workers], time-major. Each collector batch [W, T] is written in one
`storage.set` (never one step at a time). Stored per transition:

    observation, action, ("next", "observation"), ("next", "reward"), ("next", "discount")

where, with return_steps = n, the reward is the k-step return sum_j gamma^j r_{t+j}, the
discount gamma^k (1 - terminated) and the next observation s_{t+k}, k <= n. Accumulation
stops at any episode end: a termination zeroes the discount, a timeout (truncation)
keeps gamma^k and the true final observation, so the critic bootstraps there. The newest
transitions are sampleable with their partial k < n returns, as in Tonic. The discount
never comes from `done`.

Sampling is uniform with replacement over the size * W stored transitions; one update
phase gathers all its `batch_iterations` batches at once from the storage.
"""

import torch
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage

class Buffer:
    """Tonic's Buffer with its defaults; all sizes count env steps summed over workers.

    Update phases follow Tonic's `ready(steps)`: steps >= steps_before_batches and
    steps - last_phase_steps >= steps_between_batches, each phase drawing
    `batch_iterations` batches of `batch_size`. With `checkpoint=True` the stored
    transitions are part of the agent's state (exact resume; about 4 bytes per float of
    a transition, e.g. 36 B for Pendulum, 168 B for HalfCheetah); with False a resumed
    run starts from an empty replay.
    """

    def __init__(self, size=int(1e6), return_steps=1, batch_iterations=50, batch_size=100,
                 discount_factor=0.99, steps_before_batches=int(1e4), steps_between_batches=50,
                 checkpoint=True):
        self.capacity, self.return_steps = int(size), int(return_steps)
        self.batch_iterations, self.batch_size = int(batch_iterations), int(batch_size)
        self.discount_factor = discount_factor
        self.steps_before_batches, self.steps_between_batches = int(steps_before_batches), int(steps_between_batches)
        self.checkpoint = checkpoint
        self.generator = None

    def initialize(self, seed=None):
        self.generator = torch.Generator()
        self.generator.manual_seed(int(seed) if seed is not None else torch.seed())
        self.storage = self._flat = self._tail = self.workers = self.rows = None
        self.index = self.size = self.last_steps = 0

    # Update schedule.
    def ready(self, steps):
        return steps >= self.steps_before_batches and steps - self.last_steps >= self.steps_between_batches

    def phases(self, steps, batch):
        """The step counters at which Tonic runs an update phase while collecting `batch`.

        Tonic checks `ready` at every env step; this replays those checks for the batch's
        steps, counted with the batch (steps = the total so far, this batch included).
        One worker: a phase every 50 steps, the first at step 10000 (Tonic's comes one
        step later, after 10001 transitions). W workers: the same number of phases and
        batches per env step as Tonic, run at the end of each batch."""
        workers = batch.shape[0] if batch.ndim > 1 else 1
        counters = []
        for counter in range(steps - batch.numel() + workers, steps + 1, workers):
            if self.ready(counter):
                counters.append(counter)
                self.last_steps = counter
        return counters

    # Storing.
    def extend(self, batch):
        """Stores a collector batch [W, T] (or [T]) and updates the n-step returns."""
        if batch.ndim == 1:
            batch = batch.unsqueeze(0)
        workers, steps = batch.shape
        if self.storage is None:
            self._allocate(workers, steps)
        elif workers != self.workers:
            raise ValueError(f"the replay holds {self.workers} workers, this batch has {workers}")
        raw = self._raw(batch)
        tail = 0 if self._tail is None else self._tail.shape[0]
        window = raw if tail == 0 else torch.cat([self._tail, raw], 0)
        rows = (torch.arange(-tail, steps) + self.index) % self.rows
        self.storage.set(rows, self._accumulate(window), set_cursor=False)
        if self.return_steps > 1:
            self._tail = window[-min(self.return_steps - 1, self.size + steps):].clone()
        self.index = (self.index + steps) % self.rows
        self.size = min(self.size + steps, self.rows)

    def _allocate(self, workers, steps):
        self.workers, self.rows = workers, self.capacity // workers
        if self.rows < steps + self.return_steps - 1:
            raise ValueError(f"a replay of {self.capacity} transitions is too small for batches of "
                             f"{steps} steps x {workers} workers")
        self.storage = LazyTensorStorage(self.rows * workers, ndim=2)

    def _raw(self, batch):
        """One-step transitions, time-major [T, W], and where episodes end."""
        next_ = batch.get("next")
        terminated = next_.get("terminated")
        truncated = next_.get("truncated", None)
        ends = terminated | truncated if truncated is not None else next_.get("done")
        discount = self.discount_factor * (~terminated).to(torch.float32)
        return TensorDict({
            "observation": batch.get("observation"), "action": batch.get("action"),
            "next": {"observation": next_.get("observation"), "reward": next_.get("reward").to(torch.float32),
                     "discount": discount},
            "end": ends}, batch_size=batch.shape).transpose(0, 1).contiguous()

    def _accumulate(self, window):
        """The n-step transitions of a time-major window [L, W] of one-step ones: Tonic's
        per-step accumulation, vectorized over the window (same float operations, same order)."""
        reward, discount = window.get(("next", "reward")), window.get(("next", "discount"))
        following, ends = window.get(("next", "observation")), window.get("end")
        if self.return_steps > 1:
            raw_reward, raw_discount, raw_following = reward, discount, following
            reward, discount, following = reward.clone(), discount.clone(), following.clone()
            alive, length = ~ends, window.shape[0]
            for offset in range(1, min(self.return_steps, length)):
                span = length - offset  # the positions s with a step s + offset in the window
                growing = alive[:span]
                reward[:span] = torch.where(growing, reward[:span] + discount[:span] * raw_reward[offset:],
                                            reward[:span])
                discount[:span] = torch.where(growing, discount[:span] * raw_discount[offset:], discount[:span])
                following[:span] = torch.where(growing, raw_following[offset:], following[:span])
                alive = growing & ~ends[offset:]
        return TensorDict({"observation": window.get("observation"), "action": window.get("action"),
                           "next": {"observation": following, "reward": reward, "discount": discount}},
                          batch_size=window.shape)

    # Sampling.
    def phase(self):
        """An update phase's batches, [batch_iterations, batch_size], drawn in one gather,
        uniformly with replacement from the stored transitions (Tonic's flat index: row =
        i // W, worker = i % W)."""
        if self._flat is None:  # a view of the storage's tensors, [rows * W]
            self._flat = self.storage._storage.view(-1)
        indices = torch.randint(self.size * self.workers, (self.batch_iterations * self.batch_size,),
                                generator=self.generator)
        return self._flat[indices].view(self.batch_iterations, self.batch_size)

    def update_priority(self, batch):
        """Uniform sampling keeps no priorities: nothing to update (the agents call this after
        each critic step with the batch holding the loss's per-sample TD errors)."""

    def batches(self):
        """The `batch_iterations` TensorDicts of `batch_size` transitions of a `phase()`."""
        return self.phase().unbind(0)

    # Checkpoints.
    def state_dict(self):
        state = {"index": self.index, "size": self.size, "last_steps": self.last_steps,
                 "workers": self.workers, "generator": self.generator.get_state(), "data": None,
                 "tail": None if self._tail is None else self._tail.to_dict()}
        if self.checkpoint and self.storage is not None:
            data = self.storage._storage
            # A slice would save the whole preallocated storage: copy only the filled rows.
            state["data"] = (data if self.size == self.rows else data[:self.size].clone()).to_dict()
        return state

    def load_state_dict(self, state):
        self.initialize()
        self.generator.set_state(state["generator"])
        self.last_steps = state["last_steps"]
        if state["data"] is None:  # replay not saved: start empty, with the same schedule
            return
        data = TensorDict.from_dict(state["data"], batch_dims=2)
        self._allocate(state["workers"], 1)
        self.size = state["size"]
        self.storage.set(torch.arange(self.size), data, set_cursor=False)
        self.index = state["index"]
        if state["tail"] is not None:
            self._tail = TensorDict.from_dict(state["tail"], batch_dims=2)
