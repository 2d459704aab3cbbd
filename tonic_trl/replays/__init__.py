"""Replays: `Segment` (on-policy rollouts with lambda-returns) and `Buffer` (off-policy, in-place n-step)."""

from tonic_trl.replays.segment import Segment  # noqa: E402
from tonic_trl.replays.buffer import Buffer  # noqa: E402
