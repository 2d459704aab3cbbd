"""Learning regression tests: a short run of each family must reach a score a broken update cannot.

Each test is one `python -m tonic_trl.train` process (the public command line, so that
refactors behind it do not touch these tests) on a fixed seed and a short schedule, and
checks the mean test score (Tonic's `test/episode_score/mean` column) of the last epoch
against a threshold set well below what the code reaches and well above what an agent
that does not learn gets. The reference numbers are in each test's docstring.
"""

import csv
import os
import subprocess
import sys

import pytest

ONE_THREAD = "import torch; torch.set_num_threads(1)"
# Tonic's update schedule with the first update at 1,000 steps and uniform actions until 1,000.
SHORT_WARM_UP = ("replay=tonic_trl.replays.Buffer(steps_before_batches=1000{replay}), "
                 "exploration=tonic_trl.explorations.{noise}(start_steps=1000)")


def train(folder, agent, environment, steps, epoch_steps, seed=0):
    """Runs tonic_trl.train in `folder`; returns [(steps, mean test score)] per epoch."""
    trainer = (f"tonic_trl.Trainer(steps={steps}, epoch_steps={epoch_steps}, save_steps={steps}, "
               "show_progress=False)")
    arguments = [sys.executable, "-m", "tonic_trl.train", "--header", ONE_THREAD, "--agent", agent,
                 "--environment", environment, "--trainer", trainer, "--seed", str(seed), "--name", "run"]
    env = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
    result = subprocess.run(arguments, cwd=folder, env=env, capture_output=True, text=True)
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-2000:]
    [log] = [os.path.join(root, "log.csv") for root, _, files in os.walk(folder) if "log.csv" in files]
    with open(log, newline="") as file:
        rows = list(csv.DictReader(file))
    return [(round(float(row["train/steps"])), float(row["test/episode_score/mean"])) for row in rows]


def off_policy(agent, noise="NormalActionNoise", return_steps=1):
    replay = f", return_steps={return_steps}" if return_steps != 1 else ""
    return f"tonic_trl.agents.{agent}({SHORT_WARM_UP.format(replay=replay, noise=noise)})"


def assert_learns(curve, steps, threshold):
    final_steps, final_score = curve[-1]
    assert final_steps == steps, curve
    assert final_score >= threshold, f"test score {final_score:.0f} at step {final_steps} < {threshold}: {curve}"


PENDULUM = "tonic_trl.envs.Gym('Pendulum-v1')"


def test_td3_learns_pendulum_in_6000_steps(tmp_path):
    """TD3 on Pendulum-v1, seed 0: -1,500 at the start; -174 at step 6,000 at commit 520db25
    (-186 and -268 for seeds 1 and 2). An agent that does not learn stays below -1,000: with the
    actor loss's sign flipped this run ends at -1608, with a zero discount at -1311.
    40-55 s on the shared 2-core machine (29 s of CPU)."""
    curve = train(tmp_path, off_policy("TD3"), PENDULUM, steps=6000, epoch_steps=2000)
    assert_learns(curve, 6000, threshold=-700)


@pytest.mark.slow
def test_ppo_learns_inverted_pendulum(tmp_path):
    """On-policy: PPO with Tonic's defaults on InvertedPendulum-v5, seed 0: 28, 54, 278, 228, 458
    at steps 20,480 ... 102,400 (the same curve as benchmark/data/InvertedPendulum-v5/PPO/0, which
    reaches 1,000 at 163,840; seed 1: 442 at 102,400). 164 s on the shared host."""
    curve = train(tmp_path, "tonic_trl.agents.PPO()", "tonic_trl.envs.Gym('InvertedPendulum-v5')",
                  steps=102400, epoch_steps=20480)
    assert_learns(curve, 102400, threshold=150)


@pytest.mark.slow
def test_ddpg_learns_pendulum_in_6000_steps(tmp_path):
    """Deterministic off-policy: DDPG on Pendulum-v1, seed 0: -1391, -214, -173 at steps 2,000,
    4,000, 6,000 (as benchmark/data/Pendulum-v1/DDPG/0). 92 s on the shared host."""
    curve = train(tmp_path, off_policy("DDPG"), PENDULUM, steps=6000, epoch_steps=2000)
    assert_learns(curve, 6000, threshold=-600)


@pytest.mark.slow
def test_sac_learns_pendulum_in_6000_steps(tmp_path):
    """Stochastic off-policy: SAC (fixed alpha 0.2) on Pendulum-v1, seed 0: -1644, -621, -149 at
    steps 2,000, 4,000, 6,000 (as benchmark/data/Pendulum-v1/SAC/0). 111 s on the shared host."""
    curve = train(tmp_path, off_policy("SAC", noise="NoActionNoise"), PENDULUM, steps=6000, epoch_steps=2000)
    assert_learns(curve, 6000, threshold=-600)


@pytest.mark.slow
def test_d4pg_learns_pendulum_in_6000_steps(tmp_path):
    """Distributional: D4PG (5-step returns, categorical critic) on Pendulum-v1, seed 0: -1004,
    -209, -168 at steps 2,000, 4,000, 6,000 (as benchmark/data/Pendulum-v1/D4PG/0). 120 s on the
    shared host."""
    curve = train(tmp_path, off_policy("D4PG", return_steps=5), PENDULUM, steps=6000, epoch_steps=2000)
    assert_learns(curve, 6000, threshold=-600)
