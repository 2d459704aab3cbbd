"""The fast layer's LeanCollector gives the batches of TorchRL's Collector, and falls back to it off its path."""

import gc

import pytest
import torch
from torchrl.collectors import Collector
from torchrl.envs.utils import ExplorationType

import tonic_trl
from tonic_trl.fast.collector import LeanCollector
from tonic_trl.envs import Gym, distribute


def _batches(collector_class, agent_class, environment, count, frames, **options):
    torch.manual_seed(0)  # TorchRL's random frames draw from the global generator
    env = environment()
    env.set_seed(3)
    agent = agent_class()
    agent.initialize(env.observation_spec, env.action_spec, seed=5)
    collector = collector_class(env, agent.policy, frames_per_batch=frames * env.batch_size.numel(),
                                total_frames=-1, exploration_type=ExplorationType.RANDOM, track_traj_ids=False,
                                auto_register_policy_transforms=False, **options)
    try:
        iterator = iter(collector)
        return [next(iterator) for _ in range(count)], collector
    finally:
        collector.shutdown()
        env.close()


def _assert_equal_batches(expected, got):
    assert len(expected) == len(got)
    for a, b in zip(expected, got):
        assert a.batch_size == b.batch_size and a.names == b.names
        assert set(a.keys(True, True)) == set(b.keys(True, True))
        for key in a.keys(True, True):
            assert a.get(key).dtype == b.get(key).dtype, key
            assert torch.equal(a.get(key), b.get(key)), key
            assert not b.get(key).is_inference(), key  # usable by the update's autograd


@pytest.mark.parametrize("environment", [
    lambda: Gym("Pendulum-v1", max_episode_steps=70),  # episodes end inside the batches
    lambda: distribute(lambda: Gym("Pendulum-v1", max_episode_steps=50), sequential=3),
], ids=["one worker", "three workers"])
def test_lean_batches_equal_torchrl_collector(environment):
    ppo = lambda: tonic_trl.agents.PPO()  # noqa: E731  (a Gaussian SamplingActor, its own generator)
    expected, stock = _batches(Collector, ppo, environment, 3, 60)
    got, lean = _batches(LeanCollector, ppo, environment, 3, 60)
    assert lean._lean() and type(stock) is Collector
    assert all(batch["next", "done"].any() for batch in got[1:])
    _assert_equal_batches(expected, got)


def test_lean_batches_equal_with_an_exploration_module():
    td3 = lambda: tonic_trl.agents.TD3(  # noqa: E731  (uniform warm-up steps, then noisy actions)
        exploration=tonic_trl.explorations.NormalActionNoise(start_steps=40))
    environment = lambda: Gym("Pendulum-v1", max_episode_steps=30)  # noqa: E731
    expected, _ = _batches(Collector, td3, environment, 4, 25)
    got, _ = _batches(LeanCollector, td3, environment, 4, 25)
    _assert_equal_batches(expected, got)


def test_other_configurations_run_torchrl_rollout():
    environment = lambda: Gym("Pendulum-v1", max_episode_steps=30)  # noqa: E731
    ppo = lambda: tonic_trl.agents.PPO()  # noqa: E731
    expected, _ = _batches(Collector, ppo, environment, 2, 20, init_random_frames=40)
    got, lean = _batches(LeanCollector, ppo, environment, 2, 20, init_random_frames=40)
    assert not lean._lean()
    _assert_equal_batches(expected, got)


@pytest.mark.parametrize("enabled", [True, False])
def test_garbage_collector_state_restored(enabled, monkeypatch):
    states = []
    original = torch.stack

    def stack(*args, **kwargs):  # the stack runs after the steps: the state must be back by then
        states.append(gc.isenabled())
        return original(*args, **kwargs)

    (gc.enable if enabled else gc.disable)()
    try:
        monkeypatch.setattr(torch, "stack", stack)
        _batches(LeanCollector, tonic_trl.agents.PPO, lambda: Gym("Pendulum-v1"), 1, 10)
        assert gc.isenabled() == enabled
        assert states and all(state == enabled for state in states)
    finally:
        gc.enable()


def test_lean_rollouts_stack_entry_by_entry(monkeypatch):
    from tonic_trl.fast import collector as collectors
    results = []
    original = collectors.stack_into

    def stack_into(*args):
        results.append(original(*args))
        return results[-1]

    monkeypatch.setattr(collectors, "stack_into", stack_into)
    _batches(LeanCollector, tonic_trl.agents.PPO, lambda: Gym("Pendulum-v1", max_episode_steps=15), 2, 20)
    assert len(results) == 4 and all(results)  # both batches (and their "next") stacked entry by entry


def _step_tensordicts(count=5):
    from tensordict import TensorDict
    return [TensorDict({"observation": torch.randn(2, 3), "action": torch.randn(2, 1),
                        "next": TensorDict({"observation": torch.randn(2, 3), "reward": torch.randn(2, 1)},
                                           batch_size=[2])}, batch_size=[2]) for _ in range(count)]


@pytest.mark.parametrize("dim", [0, 1])
def test_stack_into_equals_torch_stack(dim):
    from tonic_trl.fast.collector import stack_into
    steps = _step_tensordicts()
    expected = torch.stack(steps, dim)
    out = expected.clone().zero_()
    assert stack_into(steps, dim, out)
    assert all(torch.equal(out.get(key), expected.get(key)) for key in expected.keys(True, True))


@pytest.mark.parametrize("change", ["missing key", "key order", "nested key", "lazy stack"])
def test_stack_into_refuses_other_layouts(change):
    from tensordict import LazyStackedTensorDict
    from tonic_trl.fast.collector import stack_into
    steps = _step_tensordicts()
    out = torch.stack(steps, 0).clone()
    if change == "missing key":
        del steps[2]["action"]
    elif change == "key order":
        steps[3] = steps[3].select("action", "observation", "next")
    elif change == "nested key":
        steps[1]["next"].rename_key_("reward", "other")
    else:
        steps[0] = LazyStackedTensorDict(*steps[0].unbind(0))
    assert not stack_into(steps, 0, out)


# ---------------------------------------------------------------------------
# The fast layer's choice of collector, and the batches with the layer on and off


def test_the_fast_layer_chooses_the_collector():
    from tonic_trl import fast
    with fast.enabled(False):
        assert fast.lean(Collector) is Collector
    with fast.enabled(True):
        assert fast.lean(Collector) is LeanCollector
        with fast.without("collector"):  # (TONIC_TRL_FAST_WITHOUT=collector: the A/B of benchmark/env_speed.py)
            assert fast.lean(Collector) is Collector
            assert fast.lean(tonic_trl.envs.TonicEnv) is not tonic_trl.envs.TonicEnv
        with fast.without("env"):
            assert fast.lean(tonic_trl.envs.TonicEnv) is tonic_trl.envs.TonicEnv


@pytest.mark.parametrize("agent, environment", [
    ((tonic_trl.agents.PPO, {}), lambda: distribute(lambda: Gym("Pendulum-v1", max_episode_steps=35), sequential=3)),
    ((tonic_trl.agents.TD3, {"exploration": tonic_trl.explorations.NormalActionNoise(start_steps=30)}),
     lambda: Gym("HalfCheetah-v5", max_episode_steps=40)),
], ids=["PPO three workers", "TD3 one worker"])
def test_batches_equal_with_the_fast_layer_on_and_off(agent, environment):
    """The env, its transforms, the collector and the trainer's policy, each built as the layer
    chooses them."""
    agent = _checked(agent[0], **agent[1])
    from tonic_trl import fast
    batches = {}
    for flag in (False, True):
        with fast.enabled(flag):
            batches[flag], collector = _batches(fast.lean(Collector), agent, environment, 3, 25)
        assert (type(collector) is Collector) is (not flag)
    assert any(batch["next", "done"].any() for batch in batches[True])
    _assert_equal_batches(batches[False], batches[True])


def _checked(agent_class, **options):
    """An agent factory whose policy is the trainer's: the agent's own under its finite-action check."""
    from tonic_trl.trainer import _FiniteActions

    def build():
        agent = agent_class(**options)
        initialize = agent.initialize

        def initialize_checked(*args, **kwargs):
            initialize(*args, **kwargs)
            agent.policy = _FiniteActions(agent.policy, "action")
        agent.initialize = initialize_checked
        return agent
    return build


def _break_stack_into(monkeypatch):
    from tonic_trl.fast import collector as fast_collector
    original = fast_collector.stack_into

    def stack_into(tensordicts, dim, out):  # the steps in reverse order
        return original(tensordicts[::-1], dim, out)
    monkeypatch.setattr(fast_collector, "stack_into", stack_into)


def _break_acting_call(monkeypatch):
    from tonic_trl.trainer import _FiniteActions
    monkeypatch.setattr(_FiniteActions, "rollout_call", lambda self: lambda tensordict: self(tensordict).apply(
        lambda value: value * 0.5 if value.is_floating_point() else value))


@pytest.mark.parametrize("mutation", [_break_stack_into, _break_acting_call])
def test_a_broken_lean_collector_is_caught(mutation, monkeypatch):
    """Mutation checks: the lean rollout's stack and acting call, broken on purpose, change the batches."""
    from tonic_trl import fast
    ppo = _checked(tonic_trl.agents.PPO)
    environment = lambda: Gym("Pendulum-v1", max_episode_steps=30)  # noqa: E731
    with fast.enabled(False):
        expected, _ = _batches(fast.lean(Collector), ppo, environment, 2, 20)
    mutation(monkeypatch)
    with fast.enabled(True):
        got, _ = _batches(fast.lean(Collector), ppo, environment, 2, 20)
    with pytest.raises(AssertionError):
        _assert_equal_batches(expected, got)
