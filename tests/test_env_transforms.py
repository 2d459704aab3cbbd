"""Tonic's rules as TorchRL transforms (`ActionRescale`, `Timeouts`, `TimeFeature`) and
`wrap`, on TorchRL's own GymEnv / SerialEnv / DMControlEnv and on batched tonic_trl
envs whose workers end at different steps."""

import gymnasium
import numpy as np
import pytest
import torch
from gymnasium.envs.classic_control.pendulum import PendulumEnv
from torchrl.envs import Compose, GymEnv, GymWrapper, SerialEnv, StepCounter, TransformedEnv
from torchrl.envs.utils import check_env_specs

from tonic_trl.envs import ActionRescale, TimeFeature, Timeouts, TonicEnv, wrap
from tonic_trl.envs.workers import Workers

from helpers import closing  # noqa: F401  (a fixture)


@pytest.fixture(autouse=True)
def _in_tmp_path(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)



class _Ending(gymnasium.Env):
    """Terminates after `end` steps (never if None); records the actions it receives;
    asymmetric action bounds [0, 1] x [-3, 5]."""

    def __init__(self, end=None):
        self.end, self.count, self.received = end, 0, []
        self.observation_space = gymnasium.spaces.Box(-np.inf, np.inf, (2,), np.float32)
        self.action_space = gymnasium.spaces.Box(np.array([0.0, -3.0], np.float32),
                                                 np.array([1.0, 5.0], np.float32))

    def reset(self, *, seed=None, options=None):
        self.count = 0
        return np.array([0.0, 0.0], np.float32), {}

    def step(self, action):
        self.received.append(np.array(action, np.float32))
        self.count += 1
        return (np.array([self.count, 10 + self.count], np.float32), 1.0,
                self.end is not None and self.count == self.end, False, {})


def _tonic_batch(ends):
    return TonicEnv(Workers([_Ending(end) for end in ends]), name="ending")


def _serial_batch(ends):
    return SerialEnv(len(ends), [lambda end=end: GymWrapper(_Ending(end)) for end in ends])


def _steps(env, actions):
    td = env.reset()
    stepped, roots = [], [td.clone()]
    for action in actions:
        td.set("action", torch.as_tensor(action, dtype=torch.float32).expand(env.action_spec.shape).clone())
        done, td = env.step_and_maybe_reset(td)
        stepped.append(done.clone())
        roots.append(td.clone())
    return stepped, roots


# ---------------------------------------------------------------------------
# Specs


TRANSFORMS = {
    "Timeouts": lambda: [Timeouts(5)],
    "Timeouts terminal": lambda: [Timeouts(5, terminal=True)],
    "ActionRescale": lambda: [ActionRescale()],
    "TimeFeature": lambda: [StepCounter(), TimeFeature(5)],
    "wrap's stack": lambda: [Timeouts(5), ActionRescale(), TimeFeature(5)],
}
BASES = {
    "GymEnv": lambda: GymEnv("Pendulum-v1"),
    "tonic batch of 3": lambda: _tonic_batch([2, 3, None]),
    "SerialEnv of 3": lambda: _serial_batch([2, 3, None]),
}


@pytest.mark.parametrize("base", list(BASES))
@pytest.mark.parametrize("transforms", list(TRANSFORMS))
def test_each_transform_passes_check_env_specs(base, transforms, closing):
    env = TransformedEnv(BASES[base](), Compose(*TRANSFORMS[transforms]()))
    closing(env)
    check_env_specs(env, seed=0)


def test_wrap_passes_check_env_specs_on_dm_control(closing):
    from torchrl.envs import DMControlEnv
    env = wrap(DMControlEnv("cartpole", "swingup"), time_feature=True)
    closing(env)
    check_env_specs(env, seed=0)
    assert env.max_episode_steps == 1000  # the suite's limit, now ours
    assert env.observation_spec["observation"].shape == torch.Size([6])
    assert env.observation_spec["observation"].dtype == torch.float32
    assert torch.equal(env.action_spec.space.low, -torch.ones(1))


# ---------------------------------------------------------------------------
# ActionRescale


def test_action_rescale_against_a_hand_computation(closing):
    base = TonicEnv(Workers([_Ending()]), batched=False)
    env = TransformedEnv(base, ActionRescale())
    closing(env)
    assert torch.equal(env.action_spec.space.low, -torch.ones(2))
    assert torch.equal(env.action_spec.space.high, torch.ones(2))
    actions = [[-1.0, -1.0], [1.0, 1.0], [0.0, 0.0], [3.0, -9.0], [0.5, -0.25], [-4.0, 2.0]]
    stepped, _ = _steps(env, actions)
    low, high = np.array([0.0, -3.0]), np.array([1.0, 5.0])
    expected = [low + (np.clip(a, -1, 1) + 1) / 2 * (high - low) for a in np.array(actions)]
    np.testing.assert_allclose(np.array(base.workers.envs[0].received), expected, rtol=0, atol=1e-6)
    # The data keeps the agent's own action, not the clipped or rescaled one.
    assert torch.equal(stepped[3]["action"], torch.tensor([3.0, -9.0]))


def test_action_rescale_on_gymenv(monkeypatch, closing):
    received = []
    original = PendulumEnv.step
    monkeypatch.setattr(PendulumEnv, "step",
                        lambda self, u: (received.append(float(np.ravel(u)[0])), original(self, u))[1])
    env = wrap(GymEnv("Pendulum-v1"))
    closing(env)
    _steps(env, [[-1.0], [1.0], [5.0], [-7.0], [0.5], [-0.25]])
    assert received == [-2.0, 2.0, 2.0, -2.0, 1.0, -0.5]


def test_action_rescale_refuses_unbounded_actions(closing):
    from torchrl.envs.libs.gym import GymWrapper as Wrapper

    class Free(_Ending):
        def __init__(self):
            super().__init__()
            self.action_space = gymnasium.spaces.Box(-np.inf, np.inf, (2,), np.float32)

    env = TransformedEnv(Wrapper(Free()), ActionRescale())
    closing(env)
    with pytest.raises(ValueError, match="ActionRescale needs"):
        env.action_spec


# ---------------------------------------------------------------------------
# Timeouts


@pytest.mark.parametrize("terminal", [False, True])
def test_timeout_at_exactly_the_limit_on_gymenv(terminal, closing):
    env = wrap(GymEnv("Pendulum-v1"), max_episode_steps=5, terminal_timeouts=terminal)
    closing(env)
    env.set_seed(0)
    stepped, roots = _steps(env, [[0.3]] * 6)
    for index, step in enumerate(stepped[:5]):
        flags = [bool(step["next", key]) for key in ("terminated", "truncated", "done")]
        assert int(step["next", "step_count"]) == index + 1
        if index < 4:
            assert flags == [False, False, False]
        else:
            assert flags == ([True, False, True] if terminal else [False, True, True])
    # The final observation stays in ("next", "observation"); the next root is a reset.
    final = stepped[4]["next", "observation"]
    assert not torch.equal(final, roots[5]["observation"])
    assert int(roots[5]["step_count"]) == 0
    np.testing.assert_allclose(final.numpy(), _pendulum_after(stepped[4]), rtol=0, atol=1e-5)


def _pendulum_after(step):
    """Pendulum's next observation, recomputed from (cos, sin, speed) and the action."""
    cos, sin, speed = step["observation"].numpy().astype(np.float64)
    raw = PendulumEnv()
    raw.reset(seed=0)
    raw.state = np.array([np.arctan2(sin, cos), speed])
    observation, *_ = raw.step(np.array([2.0 * float(step["action"].clamp(-1, 1))], np.float32))
    return observation.astype(np.float32)


def test_wrap_lifts_gymnasium_time_limit(closing):
    env = wrap(GymEnv("Pendulum-v1"), max_episode_steps=230)
    closing(env)
    assert wrap(GymEnv("Pendulum-v1")).max_episode_steps == 200  # the suite's own, by default
    rollout = env.rollout(400, break_when_any_done=True)
    assert rollout.shape == torch.Size([230])  # not gymnasium's 200
    assert bool(rollout[-1]["next", "truncated"]) and not rollout["next", "terminated"].any()


@pytest.mark.parametrize("make_base", [_tonic_batch, _serial_batch], ids=["tonic", "SerialEnv"])
def test_partial_resets_restart_only_finished_counters(make_base, closing):
    """Workers terminating at steps 3 and 5, and one never (truncated at 6)."""
    env = wrap(make_base([3, 5, None]), max_episode_steps=6)
    closing(env)
    stepped, roots = _steps(env, [[0.0, 0.0]] * 8)
    counts = torch.stack([step["next", "step_count"].reshape(3) for step in stepped]).T.tolist()
    assert counts == [[1, 2, 3, 1, 2, 3, 1, 2], [1, 2, 3, 4, 5, 1, 2, 3], [1, 2, 3, 4, 5, 6, 1, 2]]
    root_counts = torch.stack([root["step_count"].reshape(3) for root in roots]).T.tolist()
    assert root_counts == [[0, 1, 2, 0, 1, 2, 0, 1, 2], [0, 1, 2, 3, 4, 0, 1, 2, 3],
                           [0, 1, 2, 3, 4, 5, 0, 1, 2]]
    terminated = torch.stack([step["next", "terminated"].reshape(3) for step in stepped]).T
    truncated = torch.stack([step["next", "truncated"].reshape(3) for step in stepped]).T
    assert terminated[0].nonzero().view(-1).tolist() == [2, 5]
    assert terminated[1].nonzero().view(-1).tolist() == [4]
    assert not terminated[2].any() and truncated[2].nonzero().view(-1).tolist() == [5]
    assert not truncated[:2].any()
    # Each worker's final observation is its own last state, not the reset's.
    assert stepped[2]["next", "observation"][0].tolist() == [3.0, 13.0]
    assert roots[3]["observation"][0].tolist() == [0.0, 0.0]
    assert roots[3]["observation"][1].tolist() == [3.0, 13.0]  # untouched by the other's reset


def test_timeouts_read_counts_changed_in_place(closing):
    """Timeouts reuses the numpy view of the counts it wrote: a count changed in place in the
    root (the same tensor) is the one it continues from."""
    env = wrap(_tonic_batch([None, None]), max_episode_steps=6)
    closing(env)
    td = env.reset()
    for counts, expected, truncated in (([4, 0], [5, 1], [False, False]), ([5, 1], [6, 2], [True, False])):
        td.set("action", torch.zeros(2, 2))
        stepped, td = env.step_and_maybe_reset(td)
        td.get("step_count").copy_(torch.tensor(counts).reshape(2, 1))
        td.set("action", torch.zeros(2, 2))
        stepped, td = env.step_and_maybe_reset(td)
        assert stepped["next", "step_count"].reshape(2).tolist() == expected
        assert stepped["next", "truncated"].reshape(2).tolist() == truncated


# ---------------------------------------------------------------------------
# TimeFeature


def test_time_feature_on_gymenv(closing):
    env = wrap(GymEnv("Pendulum-v1"), time_feature=True, max_episode_steps=4)
    closing(env)
    stepped, roots = _steps(env, [[0.0]] * 5)
    assert roots[0]["observation"][-1].item() == -1.0
    assert [step["next", "observation"][-1].item() for step in stepped[:4]] == [-0.5, 0.0, 0.5, 1.0]
    assert bool(stepped[3]["next", "truncated"])
    assert roots[4]["observation"][-1].item() == -1.0


def test_time_feature_per_worker_after_partial_resets(closing):
    env = wrap(_tonic_batch([3, 5, None]), max_episode_steps=6, time_feature=True)
    closing(env)
    stepped, roots = _steps(env, [[0.0, 0.0]] * 6)
    features = torch.stack([root["observation"][:, -1] for root in roots]).T
    steps = torch.tensor([[0, 1, 2, 0, 1, 2, 0], [0, 1, 2, 3, 4, 0, 1], [0, 1, 2, 3, 4, 5, 0]])
    assert torch.allclose(features, -1 + 2 * steps / 6)
    assert stepped[5]["next", "observation"][2, -1].item() == 1.0  # +1 at the limit


def test_time_feature_needs_a_limit():
    with pytest.raises(ValueError, match="time_feature needs an episode length"):
        wrap(_tonic_batch([3]), time_feature=True)


# ---------------------------------------------------------------------------
# The lean paths against TorchRL's own


def test_lean_step_equals_torchrl_transformed_env(closing):
    """TonicTransformedEnv's lean step_and_maybe_reset gives what TorchRL's TransformedEnv
    gives with the same transforms on the same kind of base env (partial resets included)."""
    lean = wrap(_tonic_batch([3, 5, None]), max_episode_steps=6, time_feature=True)
    plain = TransformedEnv(_tonic_batch([3, 5, None]),
                           Compose(Timeouts(6), ActionRescale(), TimeFeature(6)))
    closing(lean)
    closing(plain)
    assert type(plain).step_and_maybe_reset is TransformedEnv.step_and_maybe_reset
    actions = np.random.default_rng(0).uniform(-2, 2, (9, 3, 2))
    ours, _ = _steps(lean, actions)
    theirs, _ = _steps(plain, actions)
    for mine, reference in zip(ours, theirs):
        assert set(mine.keys(True, True)) == set(reference.keys(True, True))
        for key in reference.keys(True, True):
            assert torch.equal(mine[key], reference[key]), key
