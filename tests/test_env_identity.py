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
