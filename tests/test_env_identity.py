"""The transform stack gives the same trajectories as the numpy core that owned the rules
(commit 520db25): observations, rewards, flags and step counts for 2,000 steps of fixed,
partly out-of-bound actions, compared bit for bit with digests that tests/env_reference.py
wrote from the old code (tests/data/env_reference.json)."""

import json
import os

import pytest

from tests import env_reference

REFERENCE = os.path.join(os.path.dirname(__file__), "data", "env_reference.json")


@pytest.fixture(autouse=True)
def _in_tmp_path(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # MuJoCo may write MUJOCO_LOG.TXT


@pytest.mark.parametrize("case", list(env_reference.CASES))
def test_same_trajectories_as_the_numpy_core(case):
    with open(REFERENCE) as file:
        expected = json.load(file)[case]
    arrays = env_reference.trajectory(env_reference.CASES[case])
    got = env_reference.summary(arrays)
    assert set(got) == set(expected)
    for name in expected:
        assert got[name]["head"] == expected[name]["head"], name
        assert got[name]["flags"] == expected[name]["flags"], name
        assert got[name]["digest"] == expected[name]["digest"], name
    # The run crosses episode ends, so the comparison covers resets too.
    assert arrays["done"].sum() >= 2
