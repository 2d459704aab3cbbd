"""The transform stack over the numpy core gives, bit for bit, the trajectories of raw
suite envs with Tonic's rules applied by hand (tests/env_reference.py): observations,
rewards, flags and step counts over 2,000 steps of partly out-of-bound actions, across
episode ends, for one env and for three sequential workers with the time feature and
terminal timeouts.

(Until 2026-12-21 the stack was compared with digests written from the numpy core that
owned the rules, commit 520db25, under mujoco 4.0.1; mujoco 4.2.0, which a fresh install
now takes, changes HalfCheetah's trajectories in the last bits (with mujoco 4.0.1 and
dm-control 1.0.52 the digests still hold), so the reference is now computed where the
test runs, with whatever simulator is installed.)"""

import numpy as np
import pytest
import torch

from tests import env_reference


@pytest.fixture(autouse=True)
def _in_tmp_path(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # MuJoCo may write MUJOCO_LOG.TXT


@pytest.mark.parametrize("case", list(env_reference.CASES))
def test_same_trajectories_as_the_rules_by_hand(case):
    expression = env_reference.CASES[case]
    got, expected = env_reference.trajectory(expression), env_reference.by_hand(expression)
    assert set(got) == set(expected)
    for name in expected:
        assert got[name].dtype == expected[name].dtype and got[name].shape == expected[name].shape, name
        np.testing.assert_array_equal(got[name], expected[name], err_msg=name)
    # The run crosses episode ends, so the comparison covers resets too.
    assert got["done"].sum() >= 2


# ---------------------------------------------------------------------------
# The fast layer's env step (tonic_trl/fast/env.py) against the readable classes

FAST_CASES = {
    "Gym HalfCheetah-v5": "Gym('HalfCheetah-v5', max_episode_steps=70)",
    "Gym Pendulum-v1 sequential=4": "distribute(lambda: Gym('Pendulum-v1', max_episode_steps=45), sequential=4)",
    "Gym Hopper-v5 terminal time_feature": "Gym('Hopper-v5', terminal_timeouts=True, time_feature=True, "
                                           "max_episode_steps=60)",
    "ControlSuite cartpole-swingup": "ControlSuite('cartpole-swingup', max_episode_steps=80)",
    "ControlSuite walker-walk dict observation": "ControlSuite('walker-walk', max_episode_steps=50, "
                                                 "observation_keys=['orientations', 'height', 'velocity'])",
    "Bullet sequential=2": "distribute(lambda: Bullet('InvertedPendulumBulletEnv-v0', max_episode_steps=40), "
                           "sequential=2)",
    "wrap(GymEnv)": "wrap(__import__('torchrl.envs', fromlist=['GymEnv']).GymEnv('Pendulum-v1'), "
                    "max_episode_steps=50)",
    "a TorchRL transform before ours, sequential=3": (
        "wrap(__import__('torchrl.envs', fromlist=['TransformedEnv']).TransformedEnv(distribute(lambda: "
        "Gym('Pendulum-v1'), sequential=3).base_env, __import__('torchrl.envs', fromlist=['RewardScaling'])"
        ".RewardScaling(0.5, 2.0)), max_episode_steps=45)"),
}


def _stepped(expression, fast_layer, steps=240, seed=4):
    """Every entry of every step's TensorDict and of the root after it (the collector's loop),
    and the env's classes, built and stepped with the fast layer on or off."""
    from tonic_trl import fast
    with fast.enabled(fast_layer):
        env = env_reference.build(expression)
        classes = (type(env), type(env.base_env))
        try:
            env.set_seed(seed)
            tensordict = env.reset()
            rows = []
            for action in env_reference.actions(seed, tuple(env.action_spec.shape), steps):
                tensordict.set("action", torch.from_numpy(action))
                stepped, tensordict = env.step_and_maybe_reset(tensordict)
                rows.append((stepped.clone(), tensordict.clone()))
        finally:
            env.close()
    return rows, classes


def _assert_same_steps(expected, got):
    assert len(expected) == len(got)
    for index, pair in enumerate(zip(expected, got)):
        for reference, mine in zip(*pair):
            assert set(reference.keys(True, True)) == set(mine.keys(True, True)), index
            for key in reference.keys(True, True):
                assert reference.get(key).dtype == mine.get(key).dtype, (index, key)
                assert torch.equal(reference.get(key), mine.get(key)), (index, key)


@pytest.mark.parametrize("case", list(FAST_CASES))
def test_fast_layer_gives_the_readable_env_outputs(case):
    if "Bullet" in case:
        pytest.importorskip("pybullet_envs_gymnasium")
    expected, readable = _stepped(FAST_CASES[case], fast_layer=False)
    got, lean = _stepped(FAST_CASES[case], fast_layer=True)
    assert not any(kind.__module__.startswith("tonic_trl.fast") for kind in readable)
    if case != "wrap(GymEnv)":  # (no lean step over a TorchRL base env)
        assert all(kind.__module__ == "tonic_trl.fast.env" for kind in lean), lean
    assert sum(bool(stepped["next", "done"].any()) for stepped, _ in got) >= 2  # resets are covered
    _assert_same_steps(expected, got)


def _break_rescale_call(monkeypatch):
    from tonic_trl.fast import env as fast_env
    call = fast_env._Rescale.__call__
    monkeypatch.setattr(fast_env._Rescale, "__call__", lambda self, tensordict: call(self, tensordict.apply(
        lambda value: value * 0.99 if value.is_floating_point() else value)))


def _break_rescale_array(monkeypatch):
    from tonic_trl.fast import env as fast_env
    array = fast_env._Rescale.array
    monkeypatch.setattr(fast_env._Rescale, "array", lambda self, action: array(self, action * 0.99))


def _break_count(monkeypatch):
    from tonic_trl.fast import env as fast_env
    monkeypatch.setattr(fast_env._Count, "__init__", lambda self, transform: (
        setattr(self, "transform", transform), setattr(self, "last", None),
        setattr(self, "last_array", None), setattr(transform, "max_steps", transform.max_steps + 1))[0])


def _break_carried_root(monkeypatch):
    from tonic_trl.fast import env as fast_env
    monkeypatch.setattr(fast_env, "_NOT_CARRIED", ("next", "reward", "action"))  # the action left out


def _break_unsafe_tensordicts(monkeypatch):
    from tensordict import TensorDict

    from tonic_trl.fast import env as fast_env
    monkeypatch.setattr(fast_env.LeanTonicEnv, "_tensordict", lambda self, entries: TensorDict._new_unsafe(
        {key: value.flip(-1) if key == "observation" else value for key, value in entries.items()},
        batch_size=self._shape))


@pytest.mark.parametrize("mutation, case", [
    (_break_rescale_array, "Gym Pendulum-v1 sequential=4"),
    (_break_rescale_call, "a TorchRL transform before ours, sequential=3"),
    (_break_count, "Gym Pendulum-v1 sequential=4"),
    (_break_count, "a TorchRL transform before ours, sequential=3"),
    (_break_carried_root, "Gym Pendulum-v1 sequential=4"),
    (_break_unsafe_tensordicts, "Gym Pendulum-v1 sequential=4"),
], ids=lambda value: getattr(value, "__name__", value))
def test_a_broken_fast_env_step_is_caught(mutation, case, monkeypatch):
    """Mutation checks: each of the lean step's tricks, broken on purpose, fails the comparison above."""
    expected, _ = _stepped(FAST_CASES[case], fast_layer=False, steps=60)
    mutation(monkeypatch)
    got, _ = _stepped(FAST_CASES[case], fast_layer=True, steps=60)
    with pytest.raises(AssertionError):
        _assert_same_steps(expected, got)


def test_lean_tensordicts_equal_the_public_ones():
    from tensordict import TensorDict

    from tonic_trl.fast.env import _root, _set
    values = {"a": torch.arange(6.0).reshape(3, 2), "b": torch.ones(3, 1, dtype=torch.bool)}
    lean, public = TensorDict._new_unsafe(dict(values), batch_size=torch.Size([3])), TensorDict(values, batch_size=[3])
    assert (lean == public).all() and lean.batch_size == public.batch_size
    assert dict(_root(lean)) == dict(lean.items())
    _set(lean, "c", torch.zeros(3, 4))
    public.set("c", torch.zeros(3, 4))
    assert set(lean.keys(True, True)) == set(public.keys(True, True)) and (lean == public).all()
    locked = public.clone().lock_()
    with pytest.raises(RuntimeError):
        _set(locked, "d", torch.zeros(3))  # the public path, with its checks, for a locked one
