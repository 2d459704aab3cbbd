"""`FrameBuffer`: Tonic's n-step `Buffer` for stacked frames, storing each frame once.

An observation stacked by `envs.pixels.FrameStack` (the last N frames along the channels; an
episode's first stack repeats its first frame) repeats N - 1 frames of the previous one, so a
store of stacks holds every frame 2N times (N in the observation, N in the next one). Here the
storage keeps single frames and the stacks are rebuilt at sampling:
- each transition t of a worker writes one frame, the newest frame of its next observation, in a
  frame ring with N rows more than the transitions' (the oldest transition's history stays);
- each episode's first frame (its reset observation's) is kept apart, once per episode;
- the transitions in the `Buffer`'s TorchRL storage hold, instead of observations, the worker's
  step number after which each observation comes, and the step its episode starts at; the n-step
  accumulation shifts these numbers as it shifts observations, so the next observation stays
  the one k <= n steps on, and no stack reaches across an episode start.
The observation of step m of an episode starting at step e is the frames of steps m - N + 1..m,
where frame q > e is the one written after step q - 1, and frames q <= e are the first frame.
`extend` checks that the observations are such stacks (each the previous one shifted by a
frame, a first one the same frame N times), so a rebuilt stack equals the stored one.
"""

import collections

import torch
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage

from tonic_trl.replays.buffer import Buffer


class FrameBuffer(Buffer):
    """A `Buffer` (the same options, sampling and n-step returns) for observations of `frames`
    stacked frames along dim -3 (uint8 [N * C, H, W]); about one frame per transition instead of
    2N (see the module docstring)."""

    def __init__(self, frames=4, **options):
        super().__init__(**options)
        self.frames = int(frames)

    def initialize(self, seed=None, device=None):
        super().initialize(seed, device)
        self.frame_storage, self.frame_shape, self.firsts, self.first_order = None, None, {}, []
        self.steps = self.starts = self.open = None  # per worker: steps stored, episode start, episode going on

    def _allocate(self, workers, steps):
        super()._allocate(workers, steps)
        self.frame_rows = self.rows + self.frames
        self.frame_storage = LazyTensorStorage(self.frame_rows * workers, device=self.device)
        if self.steps is None:
            self.steps = torch.zeros(workers, dtype=torch.int64)
            self.starts = torch.zeros(workers, dtype=torch.int64)
            self.open = torch.zeros(workers, dtype=torch.bool)
            self.first_order = [collections.deque() for _ in range(workers)]  # each worker's episode starts

    # Storing.
    def extend(self, batch):
        if batch.ndim == 1:
            batch = batch.unsqueeze(0)
        if self.frame_storage is None:
            self._allocate(*batch.shape)
        super().extend(batch)
        self._forget_firsts()

    def _raw(self, batch):
        """The one-step transitions [T, W] with step numbers in place of observations; writes the
        new frames and first frames."""
        workers, steps = batch.shape
        observation, following = batch.get("observation"), batch.get(("next", "observation"))
        channels = self._channels(observation)
        next_ = batch.get("next")
        terminated = next_.get("terminated")
        truncated = next_.get("truncated", None)
        ends = (terminated | truncated if truncated is not None else next_.get("done")).reshape(workers, steps)
        numbers = self.steps[:, None] + torch.arange(steps)  # [W, T]: each worker's step numbers
        first = torch.cat([~self.open[:, None], ends[:, :-1].cpu()], 1)  # an episode starts at this step
        self._check_stacks(observation, following, first, ends, channels)
        starts = torch.where(first, numbers, torch.full_like(numbers, -1)).cummax(1).values
        starts = torch.where(starts < 0, self.starts[:, None], starts)
        for worker, step in first.nonzero().tolist():
            start = numbers[worker, step].item()
            self.firsts[(worker, start)] = observation[worker, step, -channels:].clone()
            self.first_order[worker].append(start)
        slots = (numbers % self.frame_rows) * workers + torch.arange(workers)[:, None]
        self.frame_shape = (channels, *following.shape[-2:])
        new_frames = following[..., -channels:, :, :].reshape(workers * steps, *self.frame_shape)
        self.frame_storage.set(slots.reshape(-1).to(self.device),
                               TensorDict({"frame": new_frames}, batch_size=[workers * steps]))
        self.steps, self.starts, self.open = numbers[:, -1] + 1, starts[:, -1], ~ends[:, -1].cpu()
        numbered = batch.exclude("observation", ("next", "observation"))
        device = batch.device if batch.device is not None else observation.device
        numbered.set("observation", (numbers - 1)[..., None].to(device))  # the observation after step number - 1
        numbered.set(("next", "observation"), numbers[..., None].to(device))  # after this step (n-step shifts it)
        raw = super()._raw(numbered)
        raw.set("start", starts.T[..., None].to(raw.device))
        return raw

    def _channels(self, observation):
        if observation.dtype != torch.uint8 or observation.ndim < 3 or observation.shape[-3] % self.frames:
            raise ValueError(f"FrameBuffer(frames={self.frames}) needs uint8 stacks of {self.frames} frames along "
                             f"dim -3, not {observation.dtype} observations of shape {tuple(observation.shape[2:])}")
        return observation.shape[-3] // self.frames

    def _check_stacks(self, observation, following, first, ends, channels):
        """Refuses observations that are not FrameStack's stacks (a rebuilt stack would differ)."""
        shifted = (following[..., :-channels, :, :] == observation[..., channels:, :, :]).flatten(2).all(-1)
        continued = (observation[:, 1:] == following[:, :-1]).flatten(2).all(-1) | ends[:, :-1]
        first_stacks = observation[first.to(observation.device)]
        repeated = (first_stacks == first_stacks[:, -channels:].repeat(1, self.frames, 1, 1)).all()
        if not (shifted.all() and continued.all() and repeated):
            raise ValueError("FrameBuffer needs observations stacked by FrameStack: each one the previous one "
                             "shifted by one frame, an episode's first one its first frame repeated")

    def _accumulate(self, window):
        transitions = super()._accumulate(window)
        transitions.set("start", window.get("start"))
        return transitions

    def _forget_firsts(self):
        """Drops the first frames of episodes that no stored transition belongs to any more (an
        episode is over once a later one starts at or before the oldest stored step)."""
        oldest = (self.steps - self.rows).tolist()
        for worker, order in enumerate(self.first_order):
            while len(order) > 1 and order[1] <= oldest[worker]:
                del self.firsts[(worker, order.popleft())]

    # Sampling.
    def _stacks(self, index, after, starts):
        """The stacks of the observations after steps `after` [B] of the workers of storage
        indices `index` [B], in episodes starting at `starts` [B]."""
        workers = index % self.workers
        positions = after[:, None] + 1 - torch.arange(self.frames - 1, -1, -1, device=after.device)  # [B, N]
        from_ring = positions > starts[:, None]
        slots = ((positions - 1).clamp(min=0) % self.frame_rows) * self.workers + workers[:, None]
        frames = self.frame_storage.get(slots.reshape(-1)).get("frame").reshape(*slots.shape, *self.frame_shape)
        firsts = torch.stack([self.firsts[(worker, start)] for worker, start in
                              zip(workers.tolist(), starts.tolist())]).to(frames.device)
        frames = torch.where(from_ring[..., None, None, None], frames, firsts[:, None])
        return frames.flatten(1, 2)  # [B, N * C, H, W]

    def _with_stacks(self, batch):
        shape = batch.shape
        flat = batch.reshape(-1)
        index, starts = flat.get("index"), flat.get("start").reshape(-1)
        observation = self._stacks(index, flat.get("observation").reshape(-1), starts)
        following = self._stacks(index, flat.get(("next", "observation")).reshape(-1), starts)
        flat = flat.exclude("start", "observation", ("next", "observation"))
        flat.set("observation", observation)
        flat.set(("next", "observation"), following)
        return flat.reshape(shape)

    def phase(self):
        return self._with_stacks(super().phase())

    def batches(self):
        for batch in super().batches():
            yield self._with_stacks(batch) if "start" in batch.keys() else batch

    # Checkpoints.
    def state_dict(self):
        state = super().state_dict()
        state["frames"] = None
        if self.checkpoint and self.frame_storage is not None:
            filled = min(int(self.steps.max()), self.frame_rows) * self.workers
            keys = sorted(self.firsts)
            state["frames"] = {
                "ring": self.frame_storage[:filled].clone().to_dict(),
                "first_keys": torch.tensor(keys, dtype=torch.int64).reshape(-1, 2),
                "first_frames": torch.stack([self.firsts[key] for key in keys]) if keys else None,
                "steps": self.steps.clone(), "starts": self.starts.clone(), "open": self.open.clone()}
        return state

    def load_state_dict(self, state):
        super().load_state_dict(state)
        frames = state.get("frames")
        if frames is None:
            self.frame_storage = None
            return
        ring = TensorDict.from_dict(frames["ring"], batch_dims=1).to(self.device)
        self.frame_storage.set(torch.arange(ring.shape[0], device=self.device), ring)
        self.steps, self.starts, self.open = frames["steps"], frames["starts"], frames["open"]
        keys = [tuple(key) for key in frames["first_keys"].tolist()]
        self.firsts = dict(zip(keys, frames["first_frames"].to(self.device))) if keys else {}
        self.first_order = [collections.deque(start for owner, start in keys if owner == worker)
                            for worker in range(self.workers)]
        self.frame_shape = tuple(ring.get("frame").shape[1:])
