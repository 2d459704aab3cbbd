"""Tests of the basic (non-learning) agents of tonic_trl.agents (Tonic §1.7) on tiny specs:
shapes, distributions, the Ornstein-Uhlenbeck recurrence and its per-worker resets,
separate train and test processes, and state_dict round trips."""

import copy
import io
import math

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Bounded, Composite, Unbounded

from tonic_trl.agents import Agent, Constant, NormalRandom, OrnsteinUhlenbeck, UniformRandom

OBSERVATION_SIZE, ACTION_SIZE = 3, 2


def specs(workers=None):
    """Observation and action specs like a TonicEnv's: batch [W], or [] when workers is None."""
    shape = () if workers is None else (workers,)
    observation_spec = Composite(
        observation=Unbounded((*shape, OBSERVATION_SIZE), dtype=torch.float32),
        step_count=Unbounded((*shape, 1), dtype=torch.int64), shape=shape)
    action_spec = Bounded(-torch.ones(*shape, ACTION_SIZE), torch.ones(*shape, ACTION_SIZE),
                          shape=(*shape, ACTION_SIZE), dtype=torch.float32)
    return observation_spec, action_spec


def make(agent, workers=None, seed=0):
    agent.initialize(*specs(workers), seed=seed)
    return agent


def inputs(workers=None, step_count=1):
    """A tensordict like the ones the collector hands to the policy."""
    shape = () if workers is None else (workers,)
    counts = torch.as_tensor(step_count, dtype=torch.int64).reshape(-1, 1)
    counts = counts.expand(*shape, 1).clone() if shape else counts.reshape(1)
    return TensorDict({"observation": torch.zeros(*shape, OBSERVATION_SIZE), "step_count": counts},
                      batch_size=shape)


def act(policy, workers=None, step_count=1):
    return policy(inputs(workers, step_count)).get("action").clone()


ALL_AGENTS = [NormalRandom, UniformRandom, OrnsteinUhlenbeck, Constant]


# ---------------------------------------------------------------------------
# Shapes and the protocol


@pytest.mark.parametrize("agent_class", ALL_AGENTS)
@pytest.mark.parametrize("workers", [None, 1, 4])
def test_actions_have_the_spec_shape(agent_class, workers):
    agent = make(agent_class(), workers)
    assert isinstance(agent, Agent)
    assert agent.name == agent_class.__name__
    for policy in (agent.policy, agent.test_policy):
        td = policy(inputs(workers))
        action = td.get("action")
        expected = (ACTION_SIZE,) if workers is None else (workers, ACTION_SIZE)
        assert tuple(action.shape) == expected
        assert action.dtype == torch.float32
        assert torch.isfinite(action).all()
        assert "action" in policy.out_keys and "observation" in policy.in_keys


@pytest.mark.parametrize("agent_class", ALL_AGENTS)
def test_update_returns_no_metrics(agent_class):
    agent = make(agent_class(), 2)
    batch = inputs(2)
    assert not agent.update(batch, 100)


# ---------------------------------------------------------------------------
# Distributions


def test_normal_random_has_mean_loc_and_std_scale():
    agent = make(NormalRandom(loc=0.5, scale=2.0), workers=1000, seed=3)
    actions = torch.cat([act(agent.policy, 1000) for _ in range(20)])  # 40,000 numbers
    assert abs(actions.mean().item() - 0.5) < 0.05
    assert abs(actions.std().item() - 2.0) < 0.05
    # Not clipped by the agent (the env clips), as in Tonic.
    assert actions.max().item() > 1.5 and actions.min().item() < -0.5
    # Every dimension, not only the pooled numbers.
    assert torch.allclose(actions.mean(0), torch.full((ACTION_SIZE,), 0.5), atol=0.07)


def test_normal_random_defaults_are_standard_normal():
    agent = make(NormalRandom(), workers=1000, seed=4)
    actions = torch.cat([act(agent.policy, 1000) for _ in range(10)])
    assert abs(actions.mean().item()) < 0.05
    assert abs(actions.std().item() - 1.0) < 0.05


def test_uniform_random_is_within_bounds_and_uniform():
    agent = make(UniformRandom(), workers=1000, seed=5)
    actions = torch.cat([act(agent.policy, 1000) for _ in range(20)])
    assert actions.min().item() >= -1.0 and actions.max().item() <= 1.0
    assert actions.min().item() < -0.99 and actions.max().item() > 0.99  # covers the range
    assert abs(actions.mean().item()) < 0.02
    assert abs(actions.std().item() - 1 / math.sqrt(3)) < 0.02
    test_actions = torch.cat([act(agent.test_policy, 1000) for _ in range(5)])
    assert test_actions.min().item() >= -1.0 and test_actions.max().item() <= 1.0


@pytest.mark.parametrize("constant", [0, 0.3, -1.0])
def test_constant_is_exact(constant):
    agent = make(Constant(constant), workers=3)
    for policy in (agent.policy, agent.test_policy):
        for step_count in (0, 1, 7):
            assert torch.equal(act(policy, 3, step_count), torch.full((3, ACTION_SIZE), float(constant)))


def test_constant_defaults_to_zero():
    agent = make(Constant(), workers=None)
    assert torch.equal(act(agent.policy), torch.zeros(ACTION_SIZE))


@pytest.mark.parametrize("agent_class", [NormalRandom, UniformRandom, OrnsteinUhlenbeck])
def test_seeds_make_actions_reproducible(agent_class):
    first, second, other = (make(agent_class(), 2, seed) for seed in (7, 7, 8))
    a = torch.stack([act(first.policy, 2) for _ in range(5)])
    b = torch.stack([act(second.policy, 2) for _ in range(5)])
    c = torch.stack([act(other.policy, 2) for _ in range(5)])
    assert torch.equal(a, b)
    assert not torch.equal(a, c)


@pytest.mark.parametrize("agent_class", [NormalRandom, UniformRandom])
def test_actions_do_not_use_the_global_generator(agent_class):
    agent = make(agent_class(), 2, seed=1)
    torch.manual_seed(0)
    a = act(agent.policy, 2)
    again = make(agent_class(), 2, seed=1)
    torch.manual_seed(123)
    torch.randn(10)
    assert torch.equal(a, act(again.policy, 2))


# ---------------------------------------------------------------------------
# Ornstein-Uhlenbeck


def ou_reference(generator, step_counts, workers, scale, clip, theta, dt):
    """Tonic's recurrence, computed here: a <- clip((1 - theta dt) a + scale sqrt(dt) clip(eps), -1, 1),
    with a zeroed for the workers whose step_count is 0."""
    actions, outputs = torch.zeros(workers, ACTION_SIZE), []
    for counts in step_counts:
        starting = torch.as_tensor(counts).reshape(workers, 1) == 0
        actions = torch.where(starting, torch.zeros(()), actions)
        noise = torch.randn((workers, ACTION_SIZE), generator=generator).clamp(-clip, clip)
        actions = ((1 - theta * dt) * actions + scale * math.sqrt(dt) * noise).clamp(-1, 1)
        outputs.append(actions.clone())
    return outputs


def generator_copy(generator):
    copy_ = torch.Generator()
    copy_.set_state(generator.get_state())
    return copy_


@pytest.mark.parametrize("parameters", [
    dict(),  # Tonic's defaults: scale 0.2, clip 2, theta 0.15, dt 0.01
    dict(scale=30.0, clip=0.5, theta=2.0, dt=0.1),  # large enough to hit both clips
])
def test_ornstein_uhlenbeck_follows_the_recurrence(parameters):
    workers = 3
    agent = make(OrnsteinUhlenbeck(**parameters), workers, seed=11)
    full = {**dict(scale=0.2, clip=2, theta=0.15, dt=0.01), **parameters}
    reference_generator = generator_copy(agent.policy.generator)
    # Worker 1 starts a new episode at step 4, worker 2 at step 6; worker 0 never does.
    step_counts = [[0, 0, 0], [1, 1, 1], [2, 2, 2], [3, 3, 3], [4, 0, 4], [5, 1, 5], [6, 2, 0], [7, 3, 1]]
    expected = ou_reference(reference_generator, step_counts, workers, **full)
    actual = [act(agent.policy, workers, counts) for counts in step_counts]
    for step, (got, want) in enumerate(zip(actual, expected)):
        torch.testing.assert_close(got, want, rtol=1e-6, atol=1e-7, msg=f"step {step}")
    stacked = torch.stack(actual)
    assert stacked.abs().max() <= 1.0
    if parameters:  # the action clip was reached
        assert (stacked.abs() == 1.0).any()


def test_ornstein_uhlenbeck_defaults():
    agent = OrnsteinUhlenbeck()
    assert (agent.scale, agent.clip, agent.theta, agent.dt) == (0.2, 2, 0.15, 0.01)


def test_ornstein_uhlenbeck_is_temporally_correlated():
    agent = make(OrnsteinUhlenbeck(scale=1.0), workers=200, seed=2)
    actions = torch.stack([act(agent.policy, 200) for _ in range(50)])  # [T, W, A]
    steps = actions[1:] - actions[:-1]
    # Consecutive actions differ by about scale * sqrt(dt) = 0.1, much less than their spread.
    assert steps.std().item() < 0.15
    assert actions[-1].std().item() > 3 * steps.std().item()


def test_ornstein_uhlenbeck_reset_is_per_worker():
    workers = 2
    agent = make(OrnsteinUhlenbeck(scale=5.0), workers, seed=0)
    for _ in range(20):
        before = act(agent.policy, workers, [5, 5])
    generator = generator_copy(agent.policy.generator)
    after = act(agent.policy, workers, [6, 0])  # worker 1's episode restarts
    noise = torch.randn((workers, ACTION_SIZE), generator=generator).clamp(-2, 2)
    step = 5.0 * math.sqrt(0.01) * noise
    torch.testing.assert_close(after[1], step[1].clamp(-1, 1))  # from 0
    torch.testing.assert_close(after[0], ((1 - 0.15 * 0.01) * before[0] + step[0]).clamp(-1, 1))
    assert not torch.allclose(after[0], step[0])


def test_ornstein_uhlenbeck_unbatched():
    agent = make(OrnsteinUhlenbeck(), workers=None, seed=1)
    generator = generator_copy(agent.policy.generator)
    actions = [act(agent.policy, None, count) for count in (0, 1, 2, 0, 1)]
    expected = ou_reference(generator, [[0], [1], [2], [0], [1]], 1, 0.2, 2, 0.15, 0.01)
    for got, want in zip(actions, expected):
        torch.testing.assert_close(got, want[0])


def test_ornstein_uhlenbeck_train_and_test_processes_are_separate():
    workers = 2
    counts = [[0, 0]] + [[i, i] for i in range(1, 10)]
    alone = make(OrnsteinUhlenbeck(), workers, seed=5)
    expected = [act(alone.policy, workers, c) for c in counts]

    agent = make(OrnsteinUhlenbeck(), workers, seed=5)
    actual = []
    for index, c in enumerate(counts):
        actual.append(act(agent.policy, workers, c))
        if index == 4:  # a test episode in the middle: its own process and generator
            test_actions = [act(agent.test_policy, None, t) for t in range(6)]
    for got, want in zip(actual, expected):
        assert torch.equal(got, want)
    assert agent.policy.generator is not agent.test_policy.generator
    assert agent.policy is not agent.test_policy
    # The test process starts at 0 and follows its own noise.
    first_test = test_actions[0]
    assert first_test.abs().max() <= 0.2 * math.sqrt(0.01) * 2 + 1e-6
    assert not torch.equal(first_test, expected[0][0])


@pytest.mark.parametrize("agent_class", [NormalRandom, UniformRandom])
def test_train_and_test_generators_are_separate(agent_class):
    agent = make(agent_class(), 2, seed=0)
    train = act(agent.policy, 2)
    reference = make(agent_class(), 2, seed=0)
    for _ in range(3):
        act(reference.test_policy, 2)  # drawing test actions does not move the train stream
    assert torch.equal(act(reference.policy, 2), train)
    assert not torch.equal(act(agent.test_policy, 2), train)


# ---------------------------------------------------------------------------
# state_dict / load_state_dict


def safe_round_trip(state):
    """Through torch.save and a weights_only load, as a checkpoint does."""
    buffer = io.BytesIO()
    torch.save(state, buffer)
    buffer.seek(0)
    return torch.load(buffer, weights_only=True)


@pytest.mark.parametrize("agent_class", ALL_AGENTS)
def test_state_dict_round_trip_reproduces_the_next_actions(agent_class):
    workers = 3
    agent = make(agent_class(), workers, seed=9)
    for count in range(5):
        act(agent.policy, workers, count)
        act(agent.test_policy, None, count)
    state = safe_round_trip(copy.deepcopy(agent.state_dict()))
    expected_train = [act(agent.policy, workers, c) for c in (5, 6, 0, 1)]
    expected_test = [act(agent.test_policy, None, c) for c in (5, 6)]

    restored = make(agent_class(), workers, seed=1234)  # another seed: everything must come from the state
    restored.load_state_dict(state)
    assert all(torch.equal(a, b) for a, b in zip(
        [act(restored.policy, workers, c) for c in (5, 6, 0, 1)], expected_train))
    assert all(torch.equal(a, b) for a, b in zip(
        [act(restored.test_policy, None, c) for c in (5, 6)], expected_test))


def test_state_dict_is_a_snapshot():
    agent = make(OrnsteinUhlenbeck(), 2, seed=0)
    act(agent.policy, 2, 0)
    state = copy.deepcopy(agent.state_dict())
    expected = act(agent.policy, 2, 1)
    for _ in range(5):
        act(agent.policy, 2, 2)  # moves on after the snapshot
    agent.load_state_dict(state)
    assert torch.equal(act(agent.policy, 2, 1), expected)
