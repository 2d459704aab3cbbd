"""Tests of the replays' Buffer: n-step returns (by hand and against Tonic's per-step loop),
the update schedule, uniform sampling (Tonic's draws), state; prioritized sampling (the
torch segment trees against brute force, frequencies, importance weights, priorities from
TD errors, state)."""

import copy
import io
import warnings

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from tonic_trl.replays import Buffer, PrioritizedSampler
from tonic_trl.replays.prioritized import MinTree, SumTree

from test_off_policy import batch


# ---------------------------------------------------------------------------
# 1. The Buffer: n-step returns, schedule, sampling, state


def hand_example():
    """2 workers, 8 steps, next observations 100 + t. Worker 0: rewards 1..8, a termination
    at t=2, a timeout at t=5; worker 1: rewards 10..80, no episode end."""
    steps = torch.arange(8.0)
    rewards = torch.stack([steps + 1, 10 * (steps + 1)])[..., None]
    next_observations = (100 + steps).expand(2, 8)[..., None].clone()
    terminated = torch.zeros(2, 8, 1, dtype=torch.bool)
    truncated = torch.zeros(2, 8, 1, dtype=torch.bool)
    terminated[0, 2], truncated[0, 5] = True, True
    observations = steps.expand(2, 8)[..., None].clone()
    return batch(observations, -observations, next_observations, rewards, terminated, truncated)


def stored(buffer, key=None):
    """The stored transitions as Tonic's [rows, W] arrays; an entry as [W, rows] (worker-major,
    for reading by eye)."""
    transitions = buffer.replay_buffer[:len(buffer)].reshape(-1, buffer.workers)
    return transitions if key is None else transitions.get(key)[..., 0].T


def test_n_step_returns_by_hand_across_a_termination_a_timeout_and_batches():
    buffer = Buffer(size=100, return_steps=3, discount_factor=0.5)
    buffer.initialize(0)
    data = hand_example()
    buffer.extend(data[:, :4])
    # After the first batch the newest transitions hold partial returns (k < 3).
    assert stored(buffer, ("next", "reward")).tolist() == [[2.75, 3.5, 3, 4], [27.5, 45, 50, 40]]
    assert stored(buffer, ("next", "discount")).tolist() == [[0, 0, 0, 0.5], [0.125, 0.125, 0.25, 0.5]]
    assert stored(buffer, ("next", "observation")).tolist() == [[102, 102, 102, 103], [102, 103, 103, 103]]
    buffer.extend(data[:, 4:])
    # t=0..2: the termination at t=2 stops the sum and zeroes the discount; t=3..5: the
    # timeout at t=5 stops it but keeps gamma^k and its true final observation 105; t=6, 7:
    # the newest, partial; worker 1: plain 3-step returns. Transition t=3 grew across batches.
    assert stored(buffer, ("next", "reward")).tolist() == [
        [2.75, 3.5, 3, 8, 8, 6, 11, 8], [27.5, 45, 62.5, 80, 97.5, 115, 110, 80]]
    assert stored(buffer, ("next", "discount")).tolist() == [
        [0, 0, 0, 0.125, 0.25, 0.5, 0.25, 0.5], [0.125] * 6 + [0.25, 0.5]]
    assert stored(buffer, ("next", "observation")).tolist() == [
        [102, 102, 102, 105, 105, 105, 107, 107], [102, 103, 104, 105, 106, 107, 107, 107]]
    assert stored(buffer, "observation").tolist() == [list(range(8))] * 2
    assert stored(buffer, "action").tolist() == [[-t for t in range(8)]] * 2


def tonic_store_loop(data, size, return_steps, discount_factor):
    """Tonic's Buffer.store + accumulate_n_steps, literally, one env step at a time (numpy)."""
    workers, steps = data.shape
    rows = size // workers
    columns = {"observations": data["observation"], "next_observations": data["next", "observation"],
               "rewards": data["next", "reward"][..., 0], "terminations": data["next", "terminated"][..., 0],
               "resets": data["next", "done"][..., 0]}
    columns = {key: value.transpose(0, 1).numpy().astype(np.float32) for key, value in columns.items()}
    columns["discounts"] = (1 - columns.pop("terminations")) * np.float32(discount_factor)
    arrays = {key: np.full((rows, *value.shape[1:]), np.nan, np.float32) for key, value in columns.items()}
    index = size_ = 0
    for step in range(steps):
        new = {key: value[step] for key, value in columns.items()}
        for key, value in new.items():
            arrays[key][index] = value
        masks = np.ones(workers, np.float32)
        for offset in range(min(size_, return_steps - 1)):
            row = (index - offset - 1) % rows
            masks *= 1 - arrays["resets"][row]
            arrays["rewards"][row] = arrays["rewards"][row] + arrays["discounts"][row] * new["rewards"] * masks
            arrays["discounts"][row] = np.where(masks, arrays["discounts"][row] * new["discounts"],
                                                arrays["discounts"][row])
            arrays["next_observations"][row] = np.where(masks[:, None], new["next_observations"],
                                                        arrays["next_observations"][row])
        index, size_ = (index + 1) % rows, min(size_ + 1, rows)
    return arrays


@pytest.mark.parametrize("size", [1000, 124])  # 124: the ring wraps around within the batches
def test_n_step_returns_equal_tonics_loop_exactly(size):
    generator = torch.Generator().manual_seed(0)
    workers, steps = 2, 150

    def draw(*shape):
        return torch.randn(workers, steps, *shape, generator=generator)

    data = batch(draw(3), draw(1), draw(3), draw(1), torch.rand(workers, steps, 1, generator=generator) < 0.05,
                 torch.rand(workers, steps, 1, generator=generator) < 0.05)
    buffer = Buffer(size=size, return_steps=5)
    buffer.initialize(0)
    for start in range(0, steps, 50):
        buffer.extend(data[:, start:start + 50])
    expected = tonic_store_loop(data, size, 5, 0.99)
    rows = len(buffer) // workers
    stored_ = stored(buffer)
    assert np.array_equal(stored_["next", "reward"][..., 0].numpy(), expected["rewards"][:rows])
    assert np.array_equal(stored_["next", "discount"][..., 0].numpy(), expected["discounts"][:rows])
    assert np.array_equal(stored_["next", "observation"].numpy(), expected["next_observations"][:rows])
    assert np.array_equal(stored_["observation"].numpy(), expected["observations"][:rows])


def test_one_step_buffer_stores_gamma_times_not_terminated_never_done():
    buffer = Buffer(size=100, discount_factor=0.5)
    buffer.initialize(0)
    buffer.extend(hand_example()[0])  # unbatched [T]: one worker
    assert buffer.workers == 1
    assert stored(buffer, ("next", "reward")).tolist() == [list(range(1, 9))]
    assert stored(buffer, ("next", "discount")).tolist() == [[0.5, 0.5, 0, 0.5, 0.5, 0.5, 0.5, 0.5]]


def test_capacity_is_split_across_workers_and_sampling_is_uniform_with_replacement():
    buffer = Buffer(size=9, batch_iterations=4, batch_size=1000)
    buffer.initialize(0)
    buffer.extend(hand_example()[:, :2])
    assert buffer.rows == 4 and len(buffer) == 4  # 9 // 2 rows of 2 workers, as Tonic
    batches = list(buffer.batches())
    assert len(batches) == 4 and all(part.shape == (1000,) for part in batches)
    observations = torch.cat([part["observation"][:, 0] for part in batches])
    counts = torch.bincount(observations.long(), minlength=2)
    assert counts.sum() == 4000 and (counts - 2000).abs().max() < 150  # 2 rows x 2 workers, uniform
    buffer.extend(hand_example()[:, 2:6])  # wraps: rows now hold t = 4, 5, 2, 3
    seen = torch.cat([part["observation"][:, 0] for part in buffer.batches()]).unique().tolist()
    assert seen == [2, 3, 4, 5]


def test_update_phases_follow_tonics_ready_on_the_step_counter():
    buffer = Buffer()  # phases from 10000 steps, every 50
    buffer.initialize(0)
    one_worker = TensorDict(batch_size=[50])
    counters = [buffer.phases(steps, one_worker) for steps in range(50, 10151, 50)]
    assert sum(map(len, counters)) == 4 and counters[198:] == [[], [10000], [10050], [10100], [10150]]
    buffer = Buffer(steps_before_batches=1000)
    buffer.initialize(0)
    two_workers = TensorDict(batch_size=[2, 50])  # 100 steps per batch: 2 phases per batch, as Tonic
    assert [buffer.phases(steps, two_workers) for steps in (900, 1000, 1100)] == [[], [1000], [1050, 1100]]


def test_buffer_state_round_trip_and_without_data():
    buffer = Buffer(size=100, return_steps=3)
    buffer.initialize(0)
    buffer.extend(hand_example()[:, :5])
    buffer.phases(10000, TensorDict(batch_size=[2, 5]))
    state = copy.deepcopy(buffer.state_dict())
    restored = Buffer(size=100, return_steps=3)
    restored.load_state_dict(state)
    for part in (buffer, restored):  # the tail carries on the n-step returns exactly
        part.extend(hand_example()[:, 5:])
    assert len(restored) == len(buffer) == 16 and (stored(restored) == stored(buffer)).all()
    assert (next(restored.batches()) == next(buffer.batches())).all()
    assert restored.last_steps == buffer.last_steps == 10000
    light = Buffer(size=100, return_steps=3, checkpoint=False)
    light.initialize(0)
    light.extend(hand_example())
    assert light.state_dict()["data"] is None
    empty = Buffer(size=100, return_steps=3, checkpoint=False)
    empty.load_state_dict(light.state_dict())
    assert empty.replay_buffer is None and len(empty) == 0
