"""Tests of tonic_trl.envs: specs, timeouts, time feature, action rescaling, seeding,
bad-input errors, state save/restore and dm_control crashes."""

import io
import os
import sys

import gymnasium
import numpy as np
import pytest
import torch
from gymnasium.envs.classic_control.pendulum import PendulumEnv
from torchrl.collectors import Collector
from torchrl.envs import Compose, TransformedEnv
from torchrl.envs.utils import check_env_specs, step_mdp

from tonic_trl import seeding
from tonic_trl.envs import Bullet, ControlSuite, Gym, TimeFeature, distribute, wrap
from tonic_trl.envs.wrap import for_agents

from helpers import closing  # noqa: F401  (a fixture)


# ---------------------------------------------------------------------------
# Helpers


def base_of(env):
    return env.base_env if isinstance(env, TransformedEnv) else env


def action_of(env, action):
    """`action` broadcast to the env's action shape."""
    shape = env.action_spec.shape
    return torch.as_tensor(action, dtype=torch.float32).expand(shape).clone()


def fixed_actions(env, steps, seed=0, scale=1.0):
    """Reproducible actions in the agent's units, shaped like the env's action spec."""
    rng = np.random.default_rng(seed)
    shape = tuple(env.action_spec.shape)
    return [torch.as_tensor(scale * rng.uniform(-1, 1, shape), dtype=torch.float32)
            for _ in range(steps)]


def rollout(env, actions, td=None):
    """Steps with step_and_maybe_reset; returns the stepped tensordicts (each with "next")
    and the tensordict to act on next."""
    if td is None:
        td = env.reset()
    steps = []
    for action in actions:
        td.set("action", action)
        stepped, td = env.step_and_maybe_reset(td)
        steps.append(stepped.clone())
    return steps, td


def flags(next_td):
    return (bool(next_td["terminated"].all()), bool(next_td["truncated"].all()),
            bool(next_td["done"].all()))


@pytest.fixture(autouse=True)
def _in_tmp_path(tmp_path, monkeypatch):
    """MuJoCo writes MUJOCO_LOG.TXT (walker's deprecation warning) into the working folder."""
    monkeypatch.chdir(tmp_path)



# ---------------------------------------------------------------------------
# 1. TorchRL's env contract


SPEC_BUILDERS = {
    "Pendulum-v1": lambda: Gym("Pendulum-v1"),
    "HalfCheetah-v5": lambda: Gym("HalfCheetah-v5"),
    "Hopper-v5": lambda: Gym("Hopper-v5"),
    "cartpole-balance": lambda: ControlSuite("cartpole-balance"),
    "walker-walk": lambda: ControlSuite("walker-walk"),
    "InvertedPendulumBulletEnv-v0": lambda: Bullet("InvertedPendulumBulletEnv-v0"),
    "time_feature": lambda: Gym("Pendulum-v1", time_feature=True),
    "dmc_time_feature": lambda: ControlSuite("cartpole-balance", time_feature=True,
                                             terminal_timeouts=True),
    "sequential3": lambda: distribute(lambda: Gym("Hopper-v5"), sequential=3),
    "sequential2_time_feature": lambda: distribute(
        lambda: Gym("Pendulum-v1", time_feature=True, max_episode_steps=7), sequential=2),
}


@pytest.mark.parametrize("name", list(SPEC_BUILDERS))
def test_check_env_specs(name, closing):
    env = SPEC_BUILDERS[name]()
    closing(env)
    check_env_specs(env, seed=0)
    observation = env.reset()["observation"]
    assert observation.dtype == torch.float32
    assert set(env.full_done_spec.keys()) >= {"done", "terminated", "truncated"}
    assert torch.equal(env.action_spec.space.low, -torch.ones(env.action_spec.shape))
    assert torch.equal(env.action_spec.space.high, torch.ones(env.action_spec.shape))


def test_check_env_specs_batch_shapes(closing):
    env = distribute(lambda: ControlSuite("walker-walk"), sequential=3)
    closing(env)
    assert env.batch_size == torch.Size([3])
    assert env.observation_spec["observation"].shape == torch.Size([3, 24])
    assert env.action_spec.shape == torch.Size([3, 6])
    check_env_specs(env, seed=0)


def test_parallel_distribute(closing):
    """parallel=2 x sequential=2: the contract holds, the batch is [4], and the
    workers match a sequential=4 env with the same seed (same worker seeds)."""
    builder = lambda: Gym("Pendulum-v1", max_episode_steps=6)  # noqa: E731
    env = distribute(builder, parallel=2, sequential=2)
    closing(env)
    assert env.batch_size == torch.Size([4])
    check_env_specs(env, seed=0)

    local = distribute(builder, sequential=4)
    closing(local)
    actions = fixed_actions(env, 8, seed=3)
    results = []
    for each in (env, local):
        each.set_seed(5)
        steps, _ = rollout(each, actions)
        results.append(torch.stack([step["next", "observation"] for step in steps]))
        assert bool(steps[5]["next", "truncated"].all())
    assert torch.equal(results[0], results[1])
    processes = list(base_of(env).workers.processes)
    assert len(processes) == 2 and all(process.is_alive() for process in processes)
    env.close()
    assert env.is_closed
    assert not any(process.is_alive() for process in processes)


# ---------------------------------------------------------------------------
# 2. Timeouts and terminations


@pytest.mark.parametrize("terminal_timeouts", [False, True])
def test_pendulum_timeout(terminal_timeouts, closing):
    env = Gym("Pendulum-v1", max_episode_steps=5, terminal_timeouts=terminal_timeouts)
    closing(env)
    assert env.max_episode_steps == 5
    env.set_seed(0)
    td = env.reset()
    for step in range(1, 6):
        td.set("action", action_of(env, 0.0))
        td = env.step(td)
        terminated, truncated, done = flags(td["next"])
        assert int(td["next", "step_count"]) == step
        if step < 5:
            assert (terminated, truncated, done) == (False, False, False)
        elif terminal_timeouts:
            assert (terminated, truncated, done) == (True, False, True)
        else:
            assert (terminated, truncated, done) == (False, True, True)
        td = step_mdp(td)


def test_default_gym_limit_is_ours():
    env = Gym("Pendulum-v1")
    assert env.max_episode_steps == 200
    # gymnasium's own TimeLimit is lifted: only our counter ends episodes.
    raw = base_of(env).workers.envs[0]
    wrapper = raw
    while isinstance(wrapper, gymnasium.Wrapper):
        assert not isinstance(wrapper, gymnasium.wrappers.TimeLimit)
        wrapper = wrapper.env
    env.close()


def test_hopper_falling_is_terminated(closing):
    env = Gym("Hopper-v5", max_episode_steps=1000)
    closing(env)
    env.set_seed(0)
    td = env.reset()
    for step in range(1, 1001):
        td.set("action", action_of(env, 1.0))
        td = env.step(td)
        terminated, truncated, done = flags(td["next"])
        if done:
            break
        td = step_mdp(td)
    assert (terminated, truncated, done) == (True, False, True)
    assert step < 1000


def test_timeout_keeps_final_observation(closing):
    env = Gym("Pendulum-v1", max_episode_steps=5)
    closing(env)
    env.set_seed(1)
    steps, td = rollout(env, fixed_actions(env, 12, seed=1))
    for index, step in enumerate(steps[:-1]):
        following = steps[index + 1]
        final, acted_on = step["next", "observation"], following["observation"]
        if index in (4, 9):
            assert bool(step["next", "truncated"])
            assert not torch.equal(final, acted_on)
            assert int(following["step_count"]) == 0
        else:
            assert not bool(step["next", "done"])
            assert torch.equal(final, acted_on)
    # The final observation of the episode is the state the last action led to, not a reset.
    np.testing.assert_allclose(steps[4]["next", "observation"].numpy(),
                               _pendulum_observation(steps[4]), rtol=0, atol=1e-5)


def _pendulum_observation(stepped):
    """Pendulum's observation is (cos th, sin th, thdot); rebuild it from the step before."""
    previous = stepped["observation"].numpy().astype(np.float64)
    theta = np.arctan2(previous[1], previous[0])
    raw = PendulumEnv()
    raw.reset(seed=0)
    raw.state = np.array([theta, previous[2]])
    u = 2.0 * float(stepped["action"].clamp(-1, 1))
    observation, *_ = raw.step(np.array([u], np.float32))
    return observation.astype(np.float32)


def test_collector_truncation_bootstrap_observations(closing):
    env = distribute(lambda: Gym("Pendulum-v1", max_episode_steps=5), sequential=2)
    closing(env)
    env.set_seed(2)
    collector = Collector(env, None, frames_per_batch=24, total_frames=24)
    try:
        batch = next(iter(collector))
    finally:
        collector.shutdown()
    assert batch.batch_size == torch.Size([2, 12])
    truncated = batch["next", "truncated"].squeeze(-1)
    expected = torch.zeros(12, dtype=torch.bool)
    expected[[4, 9]] = True
    assert torch.equal(truncated, expected.expand(2, 12))
    assert not batch["next", "terminated"].any()
    for worker in range(2):
        for t in range(11):
            final = batch["next", "observation"][worker, t]
            following = batch["observation"][worker, t + 1]
            if truncated[worker, t]:
                assert not torch.equal(final, following)
            else:
                assert torch.equal(final, following)


def test_control_suite_time_limit_is_truncation(closing):
    assert ControlSuite("cartpole-balance").max_episode_steps == 1000
    env = ControlSuite("cartpole-balance", max_episode_steps=10)
    closing(env)
    env.set_seed(0)
    steps, _ = rollout(env, [action_of(env, 0.0)] * 10)
    for step in steps[:-1]:
        assert flags(step["next"]) == (False, False, False)
    assert flags(steps[-1]["next"]) == (False, True, True)


def test_control_suite_own_limit_is_lifted(closing):
    """Past the suite's 1000 steps the raw env goes on (no silent reset, no flag): only the
    Timeouts transform ends episodes, here at 1003."""
    env = ControlSuite("cartpole-balance", max_episode_steps=1003)
    closing(env)
    workers = base_of(env).workers
    raw = workers.envs[0].unwrapped
    env.set_seed(0)
    env.reset()
    zeros = np.zeros((1, 1), np.float32)
    for step in range(1, 1004):
        result = workers.step(zeros)  # observations, rewards, terminated, truncated, done
        assert not result[2].any() and not result[3].any()
    timestep = raw.environment.control_timestep()
    assert raw.environment.physics.data.time == pytest.approx(1003 * timestep)


def test_builders_are_wrap_on_the_base_env(closing):
    from tonic_trl.envs import ActionRescale, TimeFeature, Timeouts, TonicEnv
    env = Gym("Pendulum-v1", time_feature=True, terminal_timeouts=True)
    closing(env)
    assert isinstance(env.base_env, TonicEnv)
    assert [type(t) for t in env.transform] == [Timeouts, ActionRescale, TimeFeature]
    assert env.transform[0].max_episode_steps == 200 and env.transform[0].terminal
    # The base env owns no rule: the env's true bounds, no step count.
    assert torch.equal(env.base_env.action_spec.space.high, torch.tensor([2.0]))
    assert "step_count" not in env.base_env.observation_spec.keys()
    unscaled = Gym("Pendulum-v1", scaled_actions=False)
    closing(unscaled)
    assert [type(t) for t in unscaled.transform] == [Timeouts]


# ---------------------------------------------------------------------------
# 3. Time feature


def test_time_feature_values(closing):
    plain = Gym("Pendulum-v1")
    env = Gym("Pendulum-v1", time_feature=True, max_episode_steps=4)
    closing(plain)
    closing(env)
    assert isinstance(env, TransformedEnv)
    transforms = list(env.transform) if isinstance(env.transform, Compose) else [env.transform]
    assert any(isinstance(t, TimeFeature) for t in transforms)
    assert env.observation_spec["observation"].shape[-1] == plain.observation_spec["observation"].shape[-1] + 1
    env.set_seed(0)
    steps, td = rollout(env, [action_of(env, 0.5)] * 5)
    assert steps[0]["observation"][-1].item() == -1.0
    assert [step["next", "observation"][-1].item() for step in steps[:4]] == [-0.5, 0.0, 0.5, 1.0]
    assert bool(steps[3]["next", "truncated"])
    assert steps[4]["observation"][-1].item() == -1.0  # after the auto reset
    assert steps[4]["next", "observation"][-1].item() == -0.5
    # The rest of the observation is the plain env's.
    assert steps[0]["observation"].shape == torch.Size([4])


def test_time_feature_odd_length_linear(closing):
    env = Gym("Pendulum-v1", time_feature=True, max_episode_steps=5)
    closing(env)
    env.set_seed(0)
    steps, _ = rollout(env, [action_of(env, 0.0)] * 5)
    values = [steps[0]["observation"][-1].item()] + [s["next", "observation"][-1].item() for s in steps]
    np.testing.assert_allclose(values, np.linspace(-1, 1, 6), rtol=0, atol=1e-6)
    assert values[0] == -1.0 and values[-1] == 1.0


def test_time_feature_distributed(closing):
    env = distribute(lambda: Gym("Pendulum-v1", time_feature=True, max_episode_steps=4), sequential=2)
    closing(env)
    assert env.observation_spec["observation"].shape == torch.Size([2, 4])
    env.set_seed(0)
    steps, _ = rollout(env, [action_of(env, 0.0)] * 5)
    assert torch.equal(steps[0]["observation"][:, -1], torch.full((2,), -1.0))
    for index, expected in enumerate([-0.5, 0.0, 0.5, 1.0]):
        assert torch.equal(steps[index]["next", "observation"][:, -1], torch.full((2,), expected))
    assert bool(steps[3]["next", "truncated"].all())
    assert torch.equal(steps[4]["observation"][:, -1], torch.full((2,), -1.0))


def test_time_feature_with_terminal_timeouts(closing):
    env = Gym("Pendulum-v1", time_feature=True, max_episode_steps=3, terminal_timeouts=True)
    closing(env)
    env.set_seed(0)
    steps, _ = rollout(env, [action_of(env, 0.0)] * 3)
    assert steps[-1]["next", "observation"][-1].item() == 1.0
    assert flags(steps[-1]["next"]) == (True, False, True)


# ---------------------------------------------------------------------------
# 4. Action rescaling


def test_base_env_steps_in_env_units(monkeypatch, closing):
    """Clip and rescale are ActionRescale's alone: the base env passes actions through."""
    received = []
    original = PendulumEnv.step
    monkeypatch.setattr(PendulumEnv, "step",
                        lambda self, u: (received.append(float(np.ravel(u)[0])), original(self, u))[1])
    env = Gym("Pendulum-v1")
    closing(env)
    env.set_seed(0)
    base = env.base_env
    td = base.reset()
    for action in (1.5, -0.7):
        td.set("action", torch.tensor([action]))
        base.step(td)
    assert received == [1.5, pytest.approx(-0.7)]


def test_pendulum_actions_end_to_end(monkeypatch, closing):
    received = []
    original = PendulumEnv.step

    def recording_step(self, u):
        received.append(float(np.asarray(u).reshape(-1)[0]))
        return original(self, u)

    monkeypatch.setattr(PendulumEnv, "step", recording_step)
    env = Gym("Pendulum-v1")
    closing(env)
    env.set_seed(4)
    agent_actions = [-1.0, 1.0, 5.0, -7.0, 0.5, 0.0]
    steps, _ = rollout(env, [action_of(env, a) for a in agent_actions])
    assert received == [-2.0, 2.0, 2.0, -2.0, 1.0, 0.0]

    # The same trajectory from a raw Pendulum, seeded as our worker is, stepped in env units.
    raw = gymnasium.make("Pendulum-v1")
    observation, _ = raw.reset(seed=seeding.worker_seeds(4, 1)[0])
    np.testing.assert_array_equal(steps[0]["observation"].numpy(), observation.astype(np.float32))
    for step, u in zip(steps, [-2.0, 2.0, 2.0, -2.0, 1.0, 0.0]):
        observation, reward, *_ = raw.step(np.array([u], np.float32))
        np.testing.assert_array_equal(step["next", "observation"].numpy(), observation.astype(np.float32))
        assert step["next", "reward"].item() == pytest.approx(float(reward), rel=1e-6)
    raw.close()


def test_unscaled_action_spec(monkeypatch, closing):
    received = []
    original = PendulumEnv.step
    monkeypatch.setattr(PendulumEnv, "step",
                        lambda self, u: (received.append(float(np.ravel(u)[0])), original(self, u))[1])
    env = Gym("Pendulum-v1", scaled_actions=False)
    closing(env)
    assert torch.equal(env.action_spec.space.low, torch.tensor([-2.0]))
    assert torch.equal(env.action_spec.space.high, torch.tensor([2.0]))
    check_env_specs(env, seed=0)
    received.clear()
    env.set_seed(0)
    rollout(env, [action_of(env, 1.0), action_of(env, -1.5)])
    assert received == [1.0, -1.5]
    scaled = Gym("HalfCheetah-v5")
    closing(scaled)
    cheetah = Gym("HalfCheetah-v5", scaled_actions=False)
    closing(cheetah)
    raw_space = base_of(cheetah).workers.envs[0].action_space
    np.testing.assert_array_equal(cheetah.action_spec.space.low.numpy(), raw_space.low)
    np.testing.assert_array_equal(cheetah.action_spec.space.high.numpy(), raw_space.high)


# ---------------------------------------------------------------------------
# 5. Seeding


def _trajectory(builder, seed, steps=30):
    env = builder()
    env.set_seed(seed)
    actions = fixed_actions(env, steps, seed=11)
    result, _ = rollout(env, actions)
    env.close()
    return torch.stack([result[0]["observation"]] + [step["next", "observation"] for step in result])


@pytest.mark.parametrize("builder", [
    lambda: Gym("HalfCheetah-v5"),
    lambda: Gym("Pendulum-v1", max_episode_steps=12),  # crosses two seeded resets
    lambda: ControlSuite("cartpole-balance", max_episode_steps=12),
], ids=["HalfCheetah-v5", "Pendulum-v1", "cartpole-balance"])
def test_same_seed_same_trajectory(builder):
    first, second = _trajectory(builder, 7), _trajectory(builder, 7)
    assert torch.equal(first, second)
    assert not torch.equal(first, _trajectory(builder, 8))


def test_reseeding_the_same_env_repeats(closing):
    env = ControlSuite("cartpole-balance")
    closing(env)
    env.set_seed(3)
    first = env.reset()["observation"]
    rollout(env, [action_of(env, 0.3)] * 3)
    env.set_seed(3)
    assert torch.equal(env.reset()["observation"], first)


def test_distributed_workers_differ(closing):
    for builder in (lambda: Gym("HalfCheetah-v5"), lambda: ControlSuite("cartpole-balance")):
        env = distribute(builder, sequential=3)
        closing(env)
        env.set_seed(0)
        actions = [torch.zeros(env.action_spec.shape)] * 10  # same actions for all workers
        steps, _ = rollout(env, actions)
        observations = torch.stack([step["next", "observation"] for step in steps], 1)  # [3, T, obs]
        for i in range(3):
            for j in range(i + 1, 3):
                assert not torch.equal(observations[i, 0], observations[j, 0])
                assert not torch.equal(observations[i], observations[j])


def test_worker_seeds():
    zero, one = seeding.worker_seeds(0, 16), seeding.worker_seeds(1, 16)
    assert len(set(zero)) == 16 and len(set(one)) == 16
    assert not set(zero) & set(one)
    assert seeding.worker_seeds(0, 16) == zero
    assert seeding.worker_seeds(0, 4) == zero[:4]
    for seed, workers in ((0, zero), (1, one)):
        assert seeding.test_env_seed(seed) not in workers
        assert seeding.test_env_seed(seed) != seeding.agent_seed(seed)
    assert seeding.test_env_seed(0) != seeding.test_env_seed(1)
    assert all(0 <= s < 2 ** 32 for s in zero + one)


def test_env_uses_derived_worker_seeds(closing):
    env = Gym("Pendulum-v1")
    closing(env)
    env.set_seed(9)
    observation = env.reset()["observation"].numpy()
    raw = gymnasium.make("Pendulum-v1")
    expected, _ = raw.reset(seed=seeding.worker_seeds(9, 1)[0])
    np.testing.assert_array_equal(observation, expected.astype(np.float32))
    other, _ = raw.reset(seed=seeding.test_env_seed(9))
    assert not np.array_equal(observation, other.astype(np.float32))
    raw.close()


# ---------------------------------------------------------------------------
# 6. Bad input


@pytest.mark.parametrize("name, match", [
    ("HalfCheetah-v9", r"unknown gymnasium env 'HalfCheetah-v9'.*HalfCheetah-v5"),
    ("HalfCheeta-v5", r"unknown gymnasium env 'HalfCheeta-v5'.*did you mean.*HalfCheetah-v5"),
    ("NoSuchThing-v0", r"unknown gymnasium env 'NoSuchThing-v0'"),
])
def test_unknown_gym_id(name, match):
    with pytest.raises(ValueError, match=match):
        Gym(name)


def test_unknown_bullet_id():
    with pytest.raises(ValueError, match=r"unknown gymnasium env 'AntBulletEnv-v9'.*AntBulletEnv-v0"):
        Bullet("AntBulletEnv-v9")


@pytest.mark.parametrize("name", ["walkerwalk", "a-b-c", "-walk", "walker-", ""])
def test_malformed_control_suite_name(name):
    with pytest.raises(ValueError, match=r"'domain-task'.*got"):
        ControlSuite(name)


@pytest.mark.parametrize("name, suggestion", [("walker-wakl", "walker-walk"),
                                              ("cartpol-balance", "cartpole-balance")])
def test_unknown_control_suite_task(name, suggestion):
    with pytest.raises(ValueError, match=rf"unknown ControlSuite task '{name}'.*did you mean.*{suggestion}"):
        ControlSuite(name)


def test_missing_dm_control(monkeypatch):
    monkeypatch.setitem(sys.modules, "dm_control", None)
    with pytest.raises(ImportError, match="pip install dm-control"):
        ControlSuite("walker-walk")


def test_missing_pybullet(monkeypatch):
    monkeypatch.setitem(sys.modules, "pybullet_envs_gymnasium", None)
    with pytest.raises(ImportError, match="pip install pybullet-envs-gymnasium"):
        Bullet("InvertedPendulumBulletEnv-v0")


def test_bad_distribute_counts():
    with pytest.raises(ValueError, match="parallel and sequential must be >= 1"):
        distribute(lambda: Gym("Pendulum-v1"), parallel=0)
    with pytest.raises(ValueError, match="parallel and sequential must be >= 1"):
        distribute(lambda: Gym("Pendulum-v1"), sequential=0)


# ---------------------------------------------------------------------------
# 7. State save and restore


@pytest.mark.parametrize("builder", [
    lambda: Gym("Pendulum-v1", max_episode_steps=12),
    lambda: Gym("HalfCheetah-v5", max_episode_steps=12),
    lambda: ControlSuite("cartpole-balance", max_episode_steps=12),
    lambda: distribute(lambda: Gym("Hopper-v5", max_episode_steps=12, time_feature=True), sequential=2),
], ids=["Pendulum-v1", "HalfCheetah-v5", "cartpole-balance", "Hopper-v5-sequential2-time_feature"])
def test_state_restore_resumes_exactly(builder, closing):
    env = builder()
    closing(env)
    env.set_seed(5)
    actions = fixed_actions(env, 20, seed=5)
    _, td = rollout(env, actions[:7])
    saved_observation = td["observation"].clone()
    state = env.get_state()
    # 13 more steps cross the end of the episode at step 12, so the reset's randomness
    # (the env's generator) must be restored too.
    after, _ = rollout(env, actions[7:], td)
    expected = torch.stack([step["next", "observation"] for step in after])
    assert bool(after[4]["next", "truncated"].all())

    buffer = io.BytesIO()
    torch.save(state, buffer)
    buffer.seek(0)
    loaded = torch.load(buffer, weights_only=True)

    fresh = builder()
    closing(fresh)
    fresh.set_state(loaded)
    resumed = fresh.reset()
    assert torch.equal(resumed["observation"], saved_observation)
    assert torch.all(resumed["step_count"] == 7)
    replay, _ = rollout(fresh, actions[7:], resumed)
    assert torch.equal(torch.stack([step["next", "observation"] for step in replay]), expected)
    # A later reset() is a normal one again.
    assert torch.all(fresh.reset()["step_count"] == 0)


def test_state_restore_without_continuing(closing):
    env = Gym("Pendulum-v1")
    closing(env)
    env.set_seed(0)
    rollout(env, fixed_actions(env, 4))
    fresh = Gym("Pendulum-v1")
    closing(fresh)
    fresh.set_state(env.get_state(), continue_episodes=False)
    assert int(fresh.reset()["step_count"]) == 0


# ---------------------------------------------------------------------------
# 8. dm_control physics crashes


def _crash_on_step(monkeypatch, env):
    from dm_control.rl.control import PhysicsError

    def crash(action):
        raise PhysicsError("Physics state is invalid. Warning(s) raised: mjWARN_BADQACC")

    monkeypatch.setattr(base_of(env).workers.envs[0].unwrapped.environment, "step", crash)


def test_physics_crash_is_termination_and_logged(monkeypatch, tmp_path, closing):
    run_path = tmp_path / "run"
    monkeypatch.setenv("TONIC_TRL_RUN_PATH", str(run_path))
    env = ControlSuite("cartpole-balance")
    closing(env)
    env.set_seed(0)
    steps, _ = rollout(env, [action_of(env, 0.1)] * 3)
    assert flags(steps[-1]["next"]) == (False, False, False)
    _crash_on_step(monkeypatch, env)
    td = steps[-1]
    td = step_mdp(td)
    td.set("action", action_of(env, 0.1))
    with pytest.warns(UserWarning, match="physics crash"):
        stepped, following = env.step_and_maybe_reset(td)
    assert flags(stepped["next"]) == (True, False, True)
    assert stepped["next", "reward"].item() == 0.0
    assert torch.isfinite(stepped["next", "observation"]).all()
    assert int(following["step_count"]) == 0  # a new episode starts
    text = (run_path / "crashes.txt").read_text()
    assert "cartpole-balance" in text and "PhysicsError" in text and "mjWARN_BADQACC" in text


def test_physics_crash_without_run_folder_warns(monkeypatch, tmp_path, closing):
    monkeypatch.delenv("TONIC_TRL_RUN_PATH", raising=False)
    monkeypatch.chdir(tmp_path)
    env = ControlSuite("cartpole-balance")
    closing(env)
    env.set_seed(0)
    td = env.reset()
    _crash_on_step(monkeypatch, env)
    td.set("action", action_of(env, 0.0))
    with pytest.warns(UserWarning, match="mjWARN_BADQACC"):
        td = env.step(td)
    assert flags(td["next"]) == (True, False, True)
    assert not os.listdir(tmp_path)


# ---------------------------------------------------------------------------
# Closing


def test_close_closes_the_raw_envs(monkeypatch):
    closed = []
    monkeypatch.setattr(PendulumEnv, "close", lambda self: closed.append(self))
    env = distribute(lambda: Gym("Pendulum-v1"), sequential=2)
    raws = [raw.unwrapped for raw in base_of(env).workers.envs]
    env.close()
    assert env.is_closed
    assert all(any(raw is c for c in closed) for raw in raws)


@pytest.mark.parametrize("time_feature", [False, True])
def test_distribute_survives_its_template(time_feature, monkeypatch, closing):
    """distribute builds a template env first: closing or collecting it must not close
    a raw env that the distributed env steps."""
    import gc

    closed = []
    monkeypatch.setattr(PendulumEnv, "close", lambda self: closed.append(self))
    env = distribute(lambda: Gym("Pendulum-v1", time_feature=time_feature), sequential=2)
    closing(env)
    gc.collect()
    raws = [raw.unwrapped for raw in base_of(env).workers.envs]
    assert not any(raw is c for raw in raws for c in closed)
    env.set_seed(0)
    steps, _ = rollout(env, [action_of(env, 0.0)] * 3)
    assert steps[-1]["next", "observation"].shape == torch.Size([2, 3 + time_feature])


def test_control_suite_reward_colours_at_render():
    """The reward colours are set when a frame is rendered, as the suite sets them after each
    step with visualize_reward on, and the steps themselves no longer compute them."""
    from dm_control import suite
    from tonic_trl.envs.control_suite import ControlSuiteEnv
    ours, theirs = ControlSuiteEnv("walker", "walk"), suite.load("walker", "walk", visualize_reward=True)
    ours.reset(seed=3)
    theirs.task._random = np.random.RandomState(3)
    theirs.reset()
    initial = ours.environment.physics.model.mat_rgba.copy()
    generator = np.random.default_rng(0)
    rewards = []
    for _ in range(30):
        action = generator.uniform(-1, 1, 6)
        rewards.append((ours.step(action)[1], theirs.step(action).reward))
    assert all(mine == reference for mine, reference in rewards)
    colours = theirs.physics.model.mat_rgba
    assert not np.array_equal(colours, initial)  # the suite's colours moved with the reward
    np.testing.assert_array_equal(ours.environment.physics.model.mat_rgba, initial)  # not set per step
    ours.show_reward()
    np.testing.assert_array_equal(ours.environment.physics.model.mat_rgba, colours)
    plain = ControlSuiteEnv("walker", "walk", visualize_reward=False)
    plain.reset(seed=3)
    plain.step(np.zeros(6))
    before = plain.environment.physics.model.mat_rgba.copy()
    plain.show_reward()
    np.testing.assert_array_equal(plain.environment.physics.model.mat_rgba, before)
    # Only the colouring runs at render time, not a task's own after-step bookkeeping.
    counted = []
    ours.environment.task.after_step = lambda physics: counted.append(physics)
    ours.show_reward()
    assert counted == []


# ---------------------------------------------------------------------------
# 9. TorchRL's own envs through `wrap`: state, the env given, TorchRL's tooling, batches


def _gymenv(*args, **kwargs):
    from torchrl.envs import GymEnv
    return GymEnv(*args, **kwargs)


def _dmcontrol(*args):
    from torchrl.envs import DMControlEnv
    return DMControlEnv(*args)


def _serial(count, make):
    from torchrl.envs import SerialEnv
    return SerialEnv(count, make)


def _scaled(env):
    from torchrl.envs import RewardScaling
    return TransformedEnv(env, RewardScaling(0.0, 0.1))


TORCHRL_STATE_BUILDERS = {
    "GymEnv-Hopper-time_feature": lambda: wrap(_gymenv("Hopper-v5"), max_episode_steps=12, time_feature=True),
    "GymEnv-own-limit": lambda: wrap(_gymenv("Hopper-v5", max_episode_steps=12), max_episode_steps=None),
    "DMControlEnv": lambda: wrap(_dmcontrol("cartpole", "swingup"), max_episode_steps=12),
    "SerialEnv-GymEnv": lambda: wrap(_serial(2, lambda: _gymenv("Hopper-v5")), max_episode_steps=12),
    "TransformedEnv-GymEnv": lambda: wrap(_scaled(_gymenv("Pendulum-v1")), max_episode_steps=12),
    "unwrapped-GymEnv": lambda: for_agents(_gymenv("Pendulum-v1", max_episode_steps=12)),
}


@pytest.mark.parametrize("builder", list(TORCHRL_STATE_BUILDERS.values()), ids=list(TORCHRL_STATE_BUILDERS))
def test_torchrl_env_state_restore_resumes_exactly(builder, closing):
    """As test_state_restore_resumes_exactly, on TorchRL's envs: a fresh env seeded otherwise
    continues the saved episodes, its next observation, generator and time limit included."""
    env = builder()
    closing(env)
    env.set_seed(5)
    actions = fixed_actions(env, 20, seed=5)
    _, td = rollout(env, actions[:7])
    saved_observation = td["observation"].clone()
    state = torch.load(_saved(env.get_state()), weights_only=True)
    after, _ = rollout(env, actions[7:], td)
    assert bool(after[4]["next", "done"].all())  # the episodes end at step 12 (truncated or terminated)

    fresh = builder()
    closing(fresh)
    fresh.set_seed(123)
    fresh.set_state(state)
    resumed = fresh.reset()
    assert torch.equal(resumed["observation"], saved_observation)
    replay, _ = rollout(fresh, actions[7:], resumed)
    for key in [("next", "observation"), ("next", "reward"), ("next", "truncated"), ("next", "terminated")]:
        assert torch.equal(torch.stack([step[key] for step in replay]), torch.stack([step[key] for step in after])), key
    assert not torch.equal(fresh.reset()["observation"], resumed["observation"])  # a later reset is a new episode


def _saved(state):
    buffer = io.BytesIO()
    torch.save(state, buffer)
    buffer.seek(0)
    return buffer


def test_torchrl_env_state_restore_without_continuing(closing):
    """The test env's case: the generator continues, the next reset starts a new episode."""
    env = wrap(_gymenv("Pendulum-v1"))
    closing(env)
    env.set_seed(0)
    rollout(env, fixed_actions(env, 4))
    state = env.get_state()
    expected = env.reset()
    fresh = wrap(_gymenv("Pendulum-v1"))
    closing(fresh)
    fresh.set_seed(1)
    fresh.set_state(state, continue_episodes=False)
    started = fresh.reset()
    assert int(started["step_count"]) == 0
    assert torch.equal(started["observation"], expected["observation"])


def test_torchrl_env_without_state_is_one_named_line(closing):
    from torchrl.envs import GymWrapper, ParallelEnv

    from tonic_trl.envs.state import StateError, get_state

    class Still(gymnasium.Env):
        observation_space = gymnasium.spaces.Box(-1, 1, (2,), np.float32)
        action_space = gymnasium.spaces.Box(-1, 1, (1,), np.float32)

        def reset(self, *, seed=None, options=None):
            return np.zeros(2, np.float32), {}

        def step(self, action):
            return np.zeros(2, np.float32), 0.0, False, False, {}

    still = wrap(GymWrapper(Still()), max_episode_steps=5)
    closing(still)
    still.reset()
    with pytest.raises(StateError, match=r"^the GymWrapper's Still has no state to save \(no MuJoCo data"):
        still.get_state()
    parallel = wrap(ParallelEnv(2, lambda: _gymenv("Pendulum-v1")))
    closing(parallel)
    with pytest.raises(StateError, match="ParallelEnv's workers run in other processes"):
        parallel.get_state()
    plain = _gymenv("Pendulum-v1")
    closing(plain)
    plain.reset()
    with pytest.raises(StateError, match="GymEnv does not record the observations it acts on next: wrap it"):
        get_state(plain)


def test_torchrl_env_state_refuses_another_kind_of_env(closing):
    from tonic_trl.envs.state import StateError
    ours, theirs = Gym("Pendulum-v1"), wrap(_gymenv("Pendulum-v1"))
    closing(ours)
    closing(theirs)
    for env in (ours, theirs):
        env.reset()
    with pytest.raises(StateError, match="^the checkpoint holds the state of a GymEnv, and this env is a TonicEnv$"):
        ours.set_state(theirs.get_state())
    with pytest.raises(StateError, match="state of a TonicEnv, and this env is a GymEnv"):
        theirs.set_state(ours.get_state())


def test_wrap_leaves_the_env_given_unchanged(closing):
    from torchrl.envs import RewardScaling
    gym = _gymenv("Pendulum-v1")
    closing(gym)
    wrapped = wrap(gym, max_episode_steps=50)
    assert wrapped.max_episode_steps == 50
    assert gym.rollout(300).shape == torch.Size([200])  # its own TimeLimit still ends its episodes
    assert wrap(gym).max_episode_steps == 200
    dm = _dmcontrol("cartpole", "swingup")
    closing(dm)
    wrap(dm, max_episode_steps=20).rollout(30)
    assert dm._env._step_limit == 1000  # (a rollout to it would cost 1,000 steps)
    scaled = _scaled(_gymenv("Pendulum-v1"))
    closing(scaled)
    given = scaled.transform
    wrapped = wrap(scaled)
    assert scaled.transform is given and type(given) is RewardScaling  # its transform stays its own
    assert type(wrapped.transform[0]) is RewardScaling and wrapped.transform[0] is not given
    assert scaled.rollout(5).shape == torch.Size([5])
    # The one change, as wrap's docstring says: a limit longer than the env's own lifts it.
    longer = _gymenv("Pendulum-v1")
    closing(longer)
    assert wrap(longer, max_episode_steps=230).rollout(400, break_when_any_done=True).shape == torch.Size([230])
    assert longer.rollout(400).shape == torch.Size([400])


def test_wrap_of_a_transformed_env_passes_torchrl_tooling(closing):
    """A TorchRL transform before ours: check_env_specs, random rollouts and a Collector's random
    frames work, and the transform runs (rewards scaled by 0.1, same seed and actions)."""
    from torchrl.collectors import Collector
    env = wrap(_scaled(_gymenv("Pendulum-v1")))
    closing(env)
    check_env_specs(env, seed=0)
    assert env.rollout(10).shape == torch.Size([10])
    collector = Collector(env, None, frames_per_batch=40, total_frames=80, init_random_frames=60)
    batches = [batch for batch in collector]
    collector.shutdown(close_env=False)
    assert [batch.numel() for batch in batches] == [40, 40]
    assert bool((batches[0]["action"].abs() <= 1).all())
    reference = wrap(_gymenv("Pendulum-v1"))
    closing(reference)
    actions = fixed_actions(env, 6, seed=2)
    rewards = []
    for each in (env, reference):
        each.set_seed(3)
        steps, _ = rollout(each, actions)
        rewards.append(torch.stack([step["next", "reward"] for step in steps]))
    torch.testing.assert_close(rewards[0], 0.1 * rewards[1], rtol=1e-6, atol=0)
    assert not torch.equal(rewards[0], rewards[1])


@pytest.mark.parametrize("batched", ["SerialEnv", "ParallelEnv"])
def test_batched_torchrl_envs_get_their_limit_and_the_time_feature(batched, closing):
    from torchrl.envs import ParallelEnv, SerialEnv
    kind = {"SerialEnv": SerialEnv, "ParallelEnv": ParallelEnv}[batched]
    env = wrap(kind(2, lambda: _gymenv("Pendulum-v1")), time_feature=True)
    closing(env)
    assert env.max_episode_steps == 200  # the workers' gymnasium limit
    assert env.observation_spec["observation"].shape == torch.Size([2, 4])
    if batched == "ParallelEnv":
        return  # (its worker processes cost seconds to start; SerialEnv steps the same transforms)
    steps, root = rollout(env, [action_of(env, [0.3])] * 201)
    features = torch.stack([step["next", "observation"][:, -1] for step in steps])
    counts = np.array([*range(1, 201), 1])  # the step counts after each step: the 201st follows a reset
    np.testing.assert_allclose(features.numpy(), np.repeat(-1 + 2 * counts[:, None] / 200, 2, 1), rtol=0, atol=1e-6)
    assert torch.equal(root["observation"][:, -1], torch.full((2,), -0.99))
    assert [int(step["next", "truncated"].sum()) for step in steps].count(2) == 1
    with pytest.raises(ValueError, match="different episode limits"):
        wrap(SerialEnv(2, [lambda: _gymenv("Pendulum-v1"), lambda: _gymenv("Pendulum-v1", max_episode_steps=9)]))
