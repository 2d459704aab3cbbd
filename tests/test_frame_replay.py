"""FrameBuffer: the stacks rebuilt from single frames equal the stacks the env produced (across
episode ends, truncations, n-step windows and ring wraps), exact resume, memory against Buffer."""

import gymnasium
import numpy as np
import pytest
import torch
from torchrl.envs import ToTensorImage

from tonic_trl.envs import distribute
from tonic_trl.envs.pixels import build_images
from tonic_trl.replays import Buffer
from tonic_trl.replays.frames import FrameBuffer


class NoiseGame(gymnasium.Env):
    """Random uint8 frames; an episode terminates with probability 1/6 per step."""

    action_space = gymnasium.spaces.Discrete(3)

    def __init__(self, side=8):
        self.observation_space = gymnasium.spaces.Box(0, 255, (side, side, 1), np.uint8)

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        return self.np_random.integers(0, 256, self.observation_space.shape, np.uint8), {}

    def step(self, action):
        frame = self.np_random.integers(0, 256, self.observation_space.shape, np.uint8)
        return frame, float(self.np_random.normal()), bool(self.np_random.random() < 1 / 6), False, {}


def noise_env(side=8, workers=3, limit=7):
    """FrameStack'ed 4 x side x side observations; episodes truncated at `limit` steps."""
    return distribute(lambda: build_images(lambda: NoiseGame(side), "noise", [ToTensorImage(from_int=False,
                      dtype=torch.uint8, in_keys=["observation"])], frames=4, max_episode_steps=limit), 1, workers)


def batches(env, count, steps=10, seed=0):
    """`count` collector-like batches [W, steps]."""
    env.set_seed(seed)
    generator = torch.Generator().manual_seed(seed)
    root = env.reset()
    for _ in range(count):
        transitions = []
        for _ in range(steps):
            root["action"] = torch.randint(0, 3, env.batch_size, generator=generator)
            step, root = env.step_and_maybe_reset(root)
            transitions.append(step.exclude("step_count", ("next", "step_count")).clone())
        yield torch.stack(transitions, 1)


def stored(buffer):
    """Every stored transition, with its observations (rebuilt for a FrameBuffer)."""
    data = buffer.replay_buffer[:len(buffer)]
    if isinstance(buffer, FrameBuffer):
        data.set("index", torch.arange(len(buffer)))
        data = buffer._with_stacks(data).exclude("index")
    return data


def options():
    return dict(size=90, return_steps=3, batch_iterations=2, batch_size=16, discount_factor=0.9)


def test_rebuilt_stacks_equal_the_env_stacks_across_episode_ends_n_step_and_ring_wraps():
    env = noise_env()
    plain, frames = Buffer(**options()), FrameBuffer(frames=4, **options())
    plain.initialize(seed=1), frames.initialize(seed=1)
    ends = truncations = 0
    for batch in batches(env, 12):  # 360 transitions through a ring of 90
        ends += int(batch["next", "done"].sum())
        truncations += int(batch["next", "truncated"].sum())
        plain.extend(batch), frames.extend(batch)
        expected, rebuilt = stored(plain), stored(frames)
        assert (expected == rebuilt).all(), "a stored transition's stacks differ"
        sampled, drawn = plain.phase(), frames.phase()
        assert (sampled == drawn.select(*sampled.keys(True, True))).all()
    assert ends > 30 and truncations > 5  # the check went across many episode ends of both kinds
    assert len(frames.firsts) < 3 * 90  # first frames of finished episodes are dropped
    env.close()


def test_a_resumed_frame_buffer_continues_exactly(tmp_path):
    env = noise_env()
    data = list(batches(env, 10))
    env.close()
    whole, resumed = FrameBuffer(**options()), FrameBuffer(**options())
    whole.initialize(seed=3)
    for batch in data[:5]:
        whole.extend(batch)
    torch.save(whole.state_dict(), tmp_path / "replay.pt")
    resumed.initialize(seed=99)
    resumed.load_state_dict(torch.load(tmp_path / "replay.pt", weights_only=True))
    for batch in data[5:]:
        whole.extend(batch), resumed.extend(batch)
        assert (whole.phase() == resumed.phase()).all()
        assert (stored(whole) == stored(resumed)).all()


def test_observations_that_are_not_frame_stacks_are_refused():
    env = noise_env(workers=1)
    batch = next(batches(env, 1))
    env.close()
    buffer = FrameBuffer(**options())
    buffer.initialize(seed=0)
    shuffled = batch.clone()
    shuffled["next", "observation"] = shuffled["next", "observation"].flip(-3)
    with pytest.raises(ValueError, match="FrameBuffer needs observations stacked by FrameStack"):
        buffer.extend(shuffled)
    with pytest.raises(ValueError, match=r"needs uint8 stacks of 4 frames along dim -3, not torch.float32"):
        buffer.extend(batch.apply(lambda x: x.float() if x.dtype == torch.uint8 else x))


def test_memory_per_transition_is_under_a_third_of_stacked_storage():
    env = noise_env(side=84, workers=2, limit=50)
    plain = Buffer(size=200, batch_iterations=1, batch_size=4)
    frames = FrameBuffer(frames=4, size=200, batch_iterations=1, batch_size=4)
    plain.initialize(seed=0), frames.initialize(seed=0)
    for batch in batches(env, 12):
        plain.extend(batch), frames.extend(batch)
    env.close()
    stacked = plain.replay_buffer.storage.get(torch.arange(200)).bytes()
    single = frames.replay_buffer.storage.get(torch.arange(200)).bytes() + \
        frames.frame_storage.get(torch.arange(frames.frame_storage.max_size)).bytes() + \
        sum(frame.numel() for frame in frames.firsts.values())
    assert single / stacked <= 0.3, (single, stacked)
