"""Tests of the replays' Buffer: n-step returns (by hand and against Tonic's per-step loop),
the update schedule, uniform sampling (Tonic's draws), state, every off-policy loss's in_keys
in a sampled batch; prioritized sampling (the
torch segment trees against brute force, frequencies, importance weights, priorities from
TD errors, state)."""

import copy
import io
import warnings

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from torchrl.data import Bounded, Categorical, Composite, Unbounded

from tonic_trl import agents, losses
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


def test_uniform_sampling_is_tonics_flat_draw_through_torchrls_sampler():
    buffer = Buffer(size=100, batch_iterations=3, batch_size=7)
    buffer.initialize(5)
    buffer.extend(hand_example())
    generator = torch.Generator().manual_seed(5)
    expected = torch.randint(16, (21,), generator=generator)  # Tonic: one flat index per sample, 8 rows x 2
    phase = buffer.phase()
    assert phase.shape == (3, 7) and "priority_weight" not in phase.keys()
    assert torch.equal(phase["index"].reshape(-1), expected)
    flat = stored(buffer).reshape(-1)  # row-major: flat index = row * W + worker
    assert (phase.exclude("index", ("next", "terminated")).reshape(-1) == flat[expected]).all()  # (terminated: derived)
    assert torch.equal(phase["observation"][..., 0].reshape(-1), (expected // 2).float())
    again = Buffer(size=100, batch_iterations=3, batch_size=7)
    again.initialize(5)
    again.extend(hand_example())
    assert (torch.stack(list(again.batches())) == phase).all()  # batch by batch: the same draws
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        buffer.update_priority(phase[0].set("td_error", torch.ones(7)))  # uniform: a no-op


def test_a_checkpoint_from_before_the_torchrl_writer_loads():
    buffer = Buffer(size=12, return_steps=3)  # 6 rows of 2 workers: the ring wraps
    buffer.initialize(0)
    for start, end in ((0, 3), (3, 6), (6, 7)):
        buffer.extend(hand_example()[:, start:end])
    state = copy.deepcopy(buffer.state_dict())
    del state["writer"], state["sampler"]
    state["index"] = 1  # the old format: the ring's next row (7 rows written, 6 kept)
    restored = Buffer(size=12, return_steps=3)
    restored.load_state_dict(state)
    for part in (buffer, restored):
        part.extend(hand_example()[:, 7:])
    assert (stored(restored) == stored(buffer)).all()
    assert stored(buffer, "observation")[0].tolist() == [6, 7, 2, 3, 4, 5]


OFF_POLICY = {"DDPG": agents.DDPG, "TD3": agents.TD3, "SAC": agents.SAC, "D4PG": agents.D4PG, "TD4": agents.TD4,
              "MPO": agents.MPO, "DQN": agents.DQN, "DecQN": agents.DecQN}


def episodes(actions, workers=2, steps=40, seed=0):
    """A collector batch [W, T] with terminations at t=5, 21 (worker 0) and 9 (worker 1), a
    timeout at t=30 (worker 0); `actions`: indices of that many actions, or (size,) continuous."""
    g = torch.Generator().manual_seed(seed)
    terminated = torch.zeros(workers, steps, 1, dtype=torch.bool)
    truncated = torch.zeros_like(terminated)
    terminated[0, 5] = terminated[0, 21] = terminated[1, 9] = True
    truncated[0, 30] = True
    action = (torch.randint(actions, (workers, steps), generator=g) if isinstance(actions, int)
              else torch.rand(workers, steps, *actions, generator=g) * 2 - 1)
    return batch(torch.randn(workers, steps, 3, generator=g), action, torch.randn(workers, steps, 3, generator=g),
                 torch.randn(workers, steps, 1, generator=g), terminated, truncated)


@pytest.mark.parametrize("return_steps", ["the agent's", 1])
@pytest.mark.parametrize("name", OFF_POLICY)
def test_a_sampled_batch_holds_every_key_of_its_agents_loss_and_gives_the_same_loss(name, return_steps):
    """("next", "terminated") is the n-step window's termination (losses.MultiStep's, computed
    from the raw steps); the loss of exactly its in_keys is the batch's, bit for bit, where the
    discount is gamma (1 - terminated); an n-step batch also needs its ("next", "discount")."""
    agent = OFF_POLICY[name]() if return_steps != 1 else OFF_POLICY[name](replay=Buffer(return_steps=1))
    discrete = name == "DQN"
    agent.initialize(Composite(observation=Unbounded((3,))), Categorical(4) if discrete else Bounded(-1.0, 1.0, (2,)),
                     seed=0)
    replay, loss = agent.replay, agent.loss
    data = episodes(4 if discrete else (2,))
    replay.extend(data)
    sample = next(replay.batches())
    index = sample["index"]
    windows = losses.MultiStep(replay.discount_factor, replay.return_steps)(data)[index % 2, index // 2]
    assert sample["next", "terminated"].any() and not sample["next", "terminated"].all()
    assert torch.equal(sample["next", "terminated"], windows["next", "terminated"])
    torch.testing.assert_close(sample["next", "discount"], windows["next", "discount"], rtol=1e-6, atol=0)
    read = [*loss.in_keys, *([("next", "discount")] if replay.return_steps > 1 else [])]

    def run(part):
        torch.manual_seed(1)
        return loss(part)

    expected, output = run(sample.clone()), run(sample.select(*read))
    keys = [key for key in expected.keys() if key.startswith("loss_")]
    assert keys and keys == [key for key in output.keys() if key.startswith("loss_")]
    for key in keys:
        assert torch.equal(output[key], expected[key]), key


# ---------------------------------------------------------------------------
# 2. Prioritized sampling


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_segment_trees_equal_brute_force(dtype):
    generator = torch.Generator().manual_seed(0)
    size = 37  # not a power of two: the trees pad to 64 leaves
    sums, mins = SumTree(size, dtype), MinTree(size, dtype)
    leaves = torch.zeros(size, dtype=dtype)
    minimum = torch.full((size,), float("inf"), dtype=dtype)
    for _ in range(20):  # batches with repeated indices: the last value wins
        index = torch.randint(size, (12,), generator=generator)
        value = torch.randint(1, 9, (12,), generator=generator).to(dtype)  # small integers: exact sums
        sums[index], mins[index] = value, value
        for i, v in zip(index.tolist(), value.tolist()):
            leaves[i], minimum[i] = v, v
    assert torch.equal(sums[torch.arange(size)], leaves) and mins[3] == minimum[3].item()
    for start, end in [(0, size), (0, 20), (5, 6), (3, 30), (17, 37)]:
        assert sums.query(start, end) == leaves[start:end].sum().item()
        assert mins.query(start, end) == minimum[start:end].min().item()
    mass = torch.rand(500, generator=generator, dtype=dtype) * leaves.sum()
    mass[:3] = torch.tensor([0.0, leaves[0].item(), leaves.sum().item()], dtype=dtype)  # the bounds
    # The first index whose prefix sum is not less than the mass; past the total: size.
    assert torch.equal(sums.scan_lower_bound(mass), torch.searchsorted(leaves.cumsum(0), mass))
    assert sums.scan_lower_bound(torch.tensor([leaves.sum().item() + 1], dtype=dtype)).item() == size
    rebuilt = SumTree(size, dtype)
    rebuilt.load(leaves)
    assert torch.equal(rebuilt.values, sums.values)


def prioritized_buffer(alpha=1.0, beta=0.5, eps=1e-8, **kwargs):
    buffer = Buffer(size=100, sampler=PrioritizedSampler(100, alpha=alpha, beta=beta, eps=eps), **kwargs)
    buffer.initialize(0)
    buffer.extend(hand_example())  # 16 transitions
    return buffer


def set_priorities(buffer, td_error):
    """Gives every stored transition i the priority td_error[i], through a sampled-like batch."""
    batch_ = TensorDict({"index": torch.arange(len(td_error)), "td_error": td_error}, batch_size=[len(td_error)])
    buffer.update_priority(batch_)


def test_prioritized_sampling_follows_the_priorities_and_its_weights_are_torchrls():
    alpha, beta, eps = 0.7, 0.4, 1e-8
    buffer = prioritized_buffer(alpha, beta, eps, batch_iterations=10, batch_size=4000)
    td_error = torch.arange(16.0) % 4  # priorities 0, 1, 2, 3: index 0, 4, ... only through eps
    set_priorities(buffer, td_error)
    phase = buffer.phase()
    index, weight = phase["index"].reshape(-1), phase["priority_weight"].reshape(-1)
    p = (td_error.double() + eps) ** alpha
    frequency = torch.bincount(index, minlength=16).double() / index.numel()
    assert (frequency - p / p.sum()).abs().max() < 0.01 and frequency[::4].sum() == 0
    # TorchRL's importance weights: (N P(i))^-beta / max_j (N P(j))^-beta = (p_i / min_j p_j)^-beta.
    assert torch.allclose(weight.double(), (p[index] / p.min()) ** -beta, rtol=1e-5)
    drawn = phase.exclude("index", "priority_weight", ("next", "terminated"))  # (terminated: derived)
    assert (drawn.reshape(-1) == stored(buffer).reshape(-1)[index]).all()


def test_update_priority_sets_the_sampled_transitions_priorities_from_their_td_errors():
    alpha, eps = 0.6, 1e-8
    buffer = prioritized_buffer(alpha, eps=eps, batch_iterations=2, batch_size=5)
    trees = buffer.replay_buffer.sampler
    assert torch.equal(trees._sum_tree[torch.arange(16)], torch.ones(16))  # new: the default priority 1
    batches = buffer.batches()
    first = next(batches)
    td_error = torch.tensor([[0.5], [2.0], [0.1], [4.0], [1.5]])  # [B, 1], as a loss writes it
    buffer.update_priority(first.set("td_error", td_error))
    expected = torch.ones(16)
    for i, error in zip(first["index"].tolist(), td_error[:, 0].tolist()):
        expected[i] = (error + eps) ** alpha  # a repeated index keeps the last
    assert torch.allclose(trees._sum_tree[torch.arange(16)], expected)
    assert trees._min_tree.query(0, 16) == pytest.approx(expected.min().item())
    second = next(batches)  # drawn after the update, from the new priorities
    assert torch.allclose(second["priority_weight"], (expected[second["index"]] / expected.min()) ** -0.5)
    buffer.extend(hand_example()[:, :1])  # new transitions get the largest priority seen so far
    newest = torch.tensor([16, 17])  # row 8 of 50
    assert torch.allclose(trees._sum_tree[newest], torch.tensor((4.0 + eps) ** alpha).expand(2))


def test_prioritized_buffer_state_round_trip_through_weights_only_load():
    buffer = prioritized_buffer(batch_iterations=3, batch_size=6, return_steps=3)
    generator = torch.Generator().manual_seed(1)
    set_priorities(buffer, torch.rand(16, generator=generator))
    file = io.BytesIO()
    torch.save(buffer.state_dict(), file)
    file.seek(0)
    restored = Buffer(size=100, return_steps=3, batch_iterations=3, batch_size=6,
                      sampler=PrioritizedSampler(100, alpha=1.0, beta=0.5))
    restored.load_state_dict(torch.load(file, weights_only=True))
    for part in (buffer, restored):
        part.extend(hand_example()[:, :2])
    assert (stored(restored) == stored(buffer)).all()
    for original, copy_ in zip(buffer.batches(), restored.batches()):
        assert (original == copy_).all()
        for part, sample in ((buffer, original), (restored, copy_)):
            part.update_priority(sample.set("td_error", sample["observation"][:, 0]))
    assert (restored.phase() == buffer.phase()).all()


def test_a_sampler_smaller_than_the_replay_is_refused_in_one_line():
    buffer = Buffer(size=100, sampler=PrioritizedSampler(50, alpha=1.0, beta=0.5))
    buffer.initialize(0)
    with pytest.raises(ValueError, match="the sampler holds 50 transitions, the replay 100"):
        buffer.extend(hand_example())


def test_torch_trees_match_torchrls_own_sampler_where_its_extension_loads():
    stock = pytest.importorskip("torchrl.data").PrioritizedSampler
    try:
        reference = stock(100, alpha=0.7, beta=0.4)
    except RuntimeError as error:  # torch 2.13.0+cpu: torchrl's C++ trees do not load
        assert "SumSegmentTreeFp32 is not available" in str(error)
        pytest.skip("torchrl's C++ extension does not load with this torch")
    ours = PrioritizedSampler(100, alpha=0.7, beta=0.4)
    generator = torch.Generator().manual_seed(0)
    index, priority = torch.randint(100, (300,), generator=generator), torch.rand(300, generator=generator)
    for sampler in (reference, ours):
        sampler.update_priority(index, priority)
    mass = torch.rand(1000, generator=generator) * reference._sum_tree.query(0, 100)
    expected = torch.as_tensor(reference._sum_tree.scan_lower_bound(mass))
    assert torch.equal(ours._sum_tree.scan_lower_bound(mass), expected)
