"""Replays: `Segment` (on-policy rollouts with lambda-returns), `Buffer` (off-policy, in-place n-step,
in a TorchRL replay buffer), `FrameBuffer` (a Buffer of stacked frames, each frame stored once)
and `PrioritizedSampler` (TorchRL's, with torch segment trees)."""

from tonic_trl.replays.segment import Segment  # noqa: E402
from tonic_trl.replays.buffer import Buffer  # noqa: E402
from tonic_trl.replays.frames import FrameBuffer  # noqa: E402
from tonic_trl.replays.prioritized import PrioritizedSampler  # noqa: E402
