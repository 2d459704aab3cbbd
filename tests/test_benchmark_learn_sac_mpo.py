"""learn_sac_mpo's SB3 experiments run the seeds asked for, or their own defaults."""

import os
import sys

import pytest

# The learning scripts run as files and import their siblings by name.
sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), os.pardir, "benchmark"))
import learn_sac_mpo  # noqa: E402


@pytest.mark.parametrize("experiment, seeds, expected", [
    ("cheetah-sb3", None, [(0, False)]),
    ("cheetah-sb3", [2, 3], [(2, False), (3, False)]),
    ("cheetah-sb3-matched", None, [(seed, True) for seed in range(5)]),
    ("cheetah-sb3-matched", [4], [(4, True)]),
])
def test_sb3_experiments_follow_the_seeds(tmp_path, monkeypatch, experiment, seeds, expected):
    runs = []
    monkeypatch.setattr(learn_sac_mpo, "run_sb3", lambda root, seed, steps, epoch_steps, matched=False:
                        runs.append((seed, matched)))
    learn_sac_mpo.run(str(tmp_path), experiment, seeds)
    assert runs == expected
