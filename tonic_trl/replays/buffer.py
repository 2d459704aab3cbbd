"""Tonic's off-policy replay: a ring buffer with in-place n-step returns (Tonic §6.1), kept
in TorchRL's replay machinery: a `TensorDictReplayBuffer` with a `LazyTensorStorage`, a
`RoundRobinWriter` and a sampler (TorchRL's `RandomSampler` by default).

Tonic's arrays [rows = size // W, W workers] live flat in the storage, in their row-major
order (transition (row, worker) at index row * W + worker), so one row is W consecutive
entries and the ring over rows is the writer's ring over entries. Stored per transition:

    observation, action, ("next", "observation"), ("next", "reward"), ("next", "discount")

where, with return_steps = n, the reward is the k-step return sum_j gamma^j r_{t+j}, the
discount gamma^k (1 - terminated) and the next observation s_{t+k}, k <= n. Accumulation
stops at any episode end: a termination zeroes the discount, a timeout (truncation)
keeps gamma^k and the true final observation, so the critic bootstraps there. The newest
transitions are sampleable with their partial k < n returns, as in Tonic. The discount
never comes from `done`.

Sampling draws flat indices in [0, len(buffer)): uniformly with replacement by default
(Tonic's flat index, row = i // W, worker = i % W), or from any TorchRL sampler, e.g.
`Buffer(sampler=replays.PrioritizedSampler(int(1e6), alpha=0.6, beta=0.4))`. Batches
carry "index" (the storage indices drawn) and, from a prioritized sampler,
"priority_weight" (the importance weights); `update_priority(batch)` sets the priorities
of a batch's transitions from its "td_error". They also carry ("next", "terminated"), which
TorchRL's losses list in their in_keys: what the discount implies, discount == 0 (whether
the k steps reached a termination; with discount_factor = 0, True, which bootstraps
nothing either). The losses read the discount where a batch has it.
"""

import copy

import torch
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, PrioritizedSampler, RandomSampler, RoundRobinWriter
from torchrl.data import TensorDictReplayBuffer

from tonic_trl import seeding


class Buffer:
    """Tonic's Buffer with its defaults; all sizes count env steps summed over workers.

    `size` is the capacity in transitions (Tonic's name), split into `rows = size // W`
    rows of W workers; `len(buffer)` is the number of transitions stored. Update phases
    follow Tonic's `ready(steps)`: steps >= steps_before_batches and
    steps - last_phase_steps >= steps_between_batches, each phase drawing
    `batch_iterations` batches of `batch_size`. `sampler` is a TorchRL sampler (a copy of
    it serves each `initialize`); None is uniform with replacement, as Tonic. With
    `checkpoint=True` the stored transitions are part of the agent's state (exact resume;
    about 4 bytes per float of a transition, e.g. 36 B for Pendulum, 168 B for
    HalfCheetah); with False a resumed run starts from an empty replay.
    """

    def __init__(self, size=int(1e6), return_steps=1, batch_iterations=50, batch_size=100,
                 discount_factor=0.99, steps_before_batches=int(1e4), steps_between_batches=50,
                 checkpoint=True, sampler=None):
        self.capacity, self.return_steps = int(size), int(return_steps)
        self.batch_iterations, self.batch_size = int(batch_iterations), int(batch_size)
        self.discount_factor = discount_factor
        self.steps_before_batches, self.steps_between_batches = int(steps_before_batches), int(steps_between_batches)
        self.checkpoint = checkpoint
        self.sampler = sampler
        self.generator, self.device = None, torch.device("cpu")

    def initialize(self, seed=None, device=None):
        """Empties the replay; its storage and generator live on `device` (None: the CPU)."""
        self.device = torch.device("cpu") if device is None else torch.device(device)
        self.generator = seeding.generator(seed, self.device)
        self.replay_buffer = self._tail = self.workers = self.rows = None
        self.last_steps = 0

    @property
    def prioritized(self):
        """Whether sampling reads priorities (the agents then write their TD errors for
        `update_priority`): TorchRL's own test in `update_tensordict_priority`."""
        return isinstance(self.sampler, PrioritizedSampler)

    def __len__(self):
        return 0 if self.replay_buffer is None else len(self.replay_buffer)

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
        if self.replay_buffer is None:
            self._allocate(workers, steps)
        elif workers != self.workers:
            raise ValueError(f"the replay holds {self.workers} workers, this batch has {workers}")
        raw = self._raw(batch)
        tail = 0 if self._tail is None else self._tail.shape[0]
        window = raw if tail == 0 else torch.cat([self._tail, raw], 0)
        transitions = self._accumulate(window)
        if self.return_steps > 1:
            self._tail = window[-min(self.return_steps - 1, len(self) // workers + steps):].clone()
        index = self.replay_buffer.extend(transitions[tail:].reshape(-1))
        if tail:  # the newest stored rows, their returns grown by this batch, just before the new ones
            rewritten = (index[0] - tail * workers + torch.arange(tail * workers, device=index.device)) \
                % (self.rows * workers)
            self.replay_buffer.writer.write_at(rewritten, transitions[:tail].reshape(-1))

    def _allocate(self, workers, steps):
        self.workers, self.rows = workers, self.capacity // workers
        if self.rows < steps + self.return_steps - 1:
            raise ValueError(f"a replay of {self.capacity} transitions is too small for batches of "
                             f"{steps} steps x {workers} workers")
        if self.sampler is None:
            sampler = RandomSampler()
        else:
            capacity = getattr(self.sampler, "max_size", self.rows * workers)
            if capacity < self.rows * workers:
                raise ValueError(f"the sampler holds {capacity} transitions, the replay {self.rows * workers}")
            sampler = copy.deepcopy(self.sampler)
        self.replay_buffer = TensorDictReplayBuffer(
            storage=LazyTensorStorage(self.rows * workers, device=self.device), sampler=sampler,
            writer=RoundRobinWriter(), generator=self.generator)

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
                # (over the observation's own dims too: an image's [C, H, W], not only a vector's)
                widened = growing.reshape(*growing.shape[:2], *[1] * (following.ndim - 2))
                following[:span] = torch.where(widened, raw_following[offset:], following[:span])
                alive = growing & ~ends[offset:]
        return TensorDict({"observation": window.get("observation"), "action": window.get("action"),
                           "next": {"observation": following, "reward": reward, "discount": discount}},
                          batch_size=window.shape)

    # Sampling.
    def phase(self):
        """An update phase's batches, [batch_iterations, batch_size], drawn in one call to the
        sampler (uniform: Tonic's draws, in one gather). A prioritized sampler draws them all
        from the priorities at the start of the phase: use `batches()` to draw each batch
        after the previous one's `update_priority`, as in the PER paper."""
        return self._sampled(self.batch_iterations * self.batch_size).view(self.batch_iterations, self.batch_size)

    def batches(self):
        """The phase's `batch_iterations` batches of `batch_size`. A prioritized sampler draws
        each one when asked, after the previous batch's `update_priority`; any other sampler
        draws the phase at once (`phase()`: the same draws, one gather instead of 50)."""
        if isinstance(self.replay_buffer.sampler, PrioritizedSampler):
            for _ in range(self.batch_iterations):
                yield self._sampled(self.batch_size)
        else:
            yield from self.phase().unbind(0)

    def _sampled(self, size):
        batch = self.replay_buffer.sample(size)
        following = batch.get("next")
        following.set("terminated", following.get("discount") == 0)  # (see the module docstring)
        return batch

    def update_priority(self, batch):
        """Sets the priorities of a sampled batch's transitions ("index") from its "td_error"
        (a non-negative [B] or [B, ...] error, reduced by the sampler's `reduction`); a no-op
        unless the sampler is prioritized (TorchRL's `update_tensordict_priority`)."""
        self.replay_buffer.update_tensordict_priority(batch)

    # Checkpoints.
    def state_dict(self):
        state = {"last_steps": self.last_steps, "workers": self.workers, "generator": self.generator.get_state(),
                 "data": None, "sampler": None, "writer": None,
                 "tail": None if self._tail is None else self._tail.to_dict()}
        if self.checkpoint and self.replay_buffer is not None:
            data = self.replay_buffer[:len(self)]  # the filled rows, as [rows, W]
            # A view of part of the storage would save all of it: copy unless it is full.
            full = len(self) == self.rows * self.workers
            state["data"] = (data if full else data.clone()).reshape(-1, self.workers).to_dict()
            state["sampler"] = self.replay_buffer.sampler.state_dict()
            state["writer"] = self.replay_buffer.writer.state_dict()
        return state

    def load_state_dict(self, state):
        self.initialize(device=self.device)
        seeding.set_generator_state(self.generator, state["generator"])
        self.last_steps = state["last_steps"]
        if state["data"] is None:  # replay not saved: start empty, with the same schedule
            return
        data = TensorDict.from_dict(state["data"], batch_dims=2)
        self._allocate(state["workers"], 1)
        self.replay_buffer.extend(data.reshape(-1))
        # (Checkpoints written before the TorchRL writer hold the ring's next row as "index".)
        self.replay_buffer.writer.load_state_dict(state.get("writer") or {"_cursor": state["index"] * self.workers})
        if state.get("sampler") is not None:
            self.replay_buffer.sampler.load_state_dict(state["sampler"])
        if state["tail"] is not None:
            self._tail = TensorDict.from_dict(state["tail"], batch_dims=2).to(self.device)
