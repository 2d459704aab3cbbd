"""Replays: `Segment` (on-policy rollouts with lambda-returns) and `Buffer` (off-policy, in-place n-step)."""
