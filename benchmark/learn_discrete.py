"""Discrete actions and Q-learning: SB3's side-by-side runs.

tonic_trl's runs go through benchmark/sweep.py (their configs are on the page); this script
runs SB3's DQN and PPO on CartPole-v1 with the same budget and seeds, tested like the Trainer
(5 episodes every 10000 steps on a test env seeded apart: greedy for DQN, sampled for PPO, as
tonic_trl tests them), into benchmark/data. `python -m benchmark.report learning_discrete
--write` writes the page.

    nice -n 10 python benchmark/learn_discrete.py sb3 DQN --seeds 0 1 2
"""

import argparse
import os

from sb3_runs import learn_and_log

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "data")


def sb3_model(agent, seed):
    """RL Baselines3 Zoo's CartPole-v1 entries (hyperparams/ppo.yml "Tuned", dqn.yml "Almost
    Tuned", commit ce95481), SB3's defaults otherwise."""
    from stable_baselines3 import DQN, PPO
    from stable_baselines3.common.env_util import make_vec_env
    if agent == "PPO":
        def linear(start):
            return lambda progress: progress * start
        return PPO("MlpPolicy", make_vec_env("CartPole-v1", n_envs=8, seed=seed), n_steps=32, batch_size=256,
                   gae_lambda=0.8, gamma=0.98, n_epochs=20, ent_coef=0.0, learning_rate=linear(1e-3),
                   clip_range=linear(0.2), seed=seed, verbose=0)
    return DQN("MlpPolicy", "CartPole-v1", learning_rate=2.3e-3, batch_size=64, buffer_size=100000,
               learning_starts=1000, gamma=0.99, target_update_interval=10, train_freq=256, gradient_steps=128,
               exploration_fraction=0.16, exploration_final_eps=0.04, policy_kwargs=dict(net_arch=[256, 256]),
               seed=seed, verbose=0)


def run_sb3(agent, seed, steps=100000, epoch_steps=10000, test_episodes=5):
    path = os.path.join(ROOT, "CartPole-v1", f"SB3-{agent}", str(seed))
    learn_and_log(lambda: sb3_model(agent, seed), "CartPole-v1", path, seed, steps, epoch_steps, test_episodes,
                  deterministic=agent == "DQN")


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("action", choices=("sb3",))
    parser.add_argument("agent", choices=("DQN", "PPO"))
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    args = parser.parse_args()
    for seed in args.seeds:
        run_sb3(args.agent, seed)


if __name__ == "__main__":
    main()
