"""Learning benchmark of SAC and MPO through `python -m tonic_trl.train`.

    nice -n 10 python benchmark/learn_sac_mpo.py run pendulum --root /tmp/sac_mpo_runs
    nice -n 10 python benchmark/learn_sac_mpo.py run cartpole --root /tmp/sac_mpo_runs
    nice -n 10 python benchmark/learn_sac_mpo.py run cheetah --root /tmp/sac_mpo_runs
    nice -n 10 python benchmark/learn_sac_mpo.py run cheetah-sb3 --root /tmp/sac_mpo_runs
    nice -n 10 python benchmark/learn_sac_mpo.py run cheetah-sb3-matched --seeds 0 1 2 3 4 --root /tmp/sac_mpo_runs

Experiments (each run one thread, one at a time per `run` call; finished runs are skipped):
- pendulum: SAC and MPO on Pendulum-v1, seeds 0-2, 30k steps, with a short warm-up: the
  first update phase at 1000 steps (Tonic: 10000) and, for SAC, uniform actions until
  1000 steps (Tonic: 20000). Target: a test score >= -250.
- pendulum-auto: the option SAC(alpha="auto") (learned entropy coefficient) in the same
  setting as pendulum's SAC, next to the default fixed alpha 0.2.
- cartpole: MPO with Tonic's defaults on ControlSuite('cartpole-swingup'), seeds 0-2, 150k
  steps. Target: >= 700.
- cheetah: SAC with Tonic's defaults on HalfCheetah-v5, seed 0, 100k steps; cheetah-sb3:
  Stable-Baselines3 SAC with its defaults, the same budget and seed, tested the same way
  (5 deterministic episodes every 10k steps on a separate env). cheetah-sb3-matched: SB3 SAC
  set as close to Tonic's SAC as SB3 allows (see `matched_sb3_sac`), seeds 0-4.

The shipped runs are in benchmark/data; `python -m benchmark.report learning_sac_mpo --write`
(and `parity --write`, for the matched SB3 runs) writes their pages.
"""

import argparse
import os
import sys

from sb3_runs import learn_and_log
from train_runs import train

PENDULUM = "tonic_trl.envs.Gym('Pendulum-v1')"
SHORT_WARM_UP = {
    "SAC": "tonic_trl.agents.SAC(replay=tonic_trl.replays.Buffer(steps_before_batches=1000), "
           "exploration=tonic_trl.explorations.NoActionNoise(start_steps=1000))",
    "MPO": "tonic_trl.agents.MPO(replay=tonic_trl.replays.Buffer(return_steps=5, steps_before_batches=1000))",
    "SAC-auto": "tonic_trl.agents.SAC(alpha='auto', replay=tonic_trl.replays.Buffer(steps_before_batches=1000), "
                "exploration=tonic_trl.explorations.NoActionNoise(start_steps=1000))",
}


def trainer(steps, epoch_steps):
    return f"tonic_trl.Trainer(steps={steps}, epoch_steps={epoch_steps}, save_steps={steps // 3}, show_progress=False)"


# experiment -> list of (environment name, agent name, seed, train.py arguments, target)
EXPERIMENTS = {
    "pendulum": [("Pendulum-v1", agent, seed, ["--agent", SHORT_WARM_UP[agent], "--environment", PENDULUM,
                                               "--trainer", trainer(30000, 2000)], -250)
                 for seed in (0, 1, 2) for agent in ("SAC", "MPO")],
    "pendulum-auto": [("Pendulum-v1", "SAC-auto", seed, ["--agent", SHORT_WARM_UP["SAC-auto"], "--environment",
                                                         PENDULUM, "--trainer", trainer(30000, 2000),
                                                         "--name", "SAC-auto"], -250)
                      for seed in (0, 1, 2)],
    "cartpole": [("cartpole-swingup", "MPO", seed, ["--agent", "tonic_trl.agents.MPO()", "--environment",
                                                    "tonic_trl.envs.ControlSuite('cartpole-swingup')",
                                                    "--trainer", trainer(150000, 10000)], 700)
                 for seed in (0, 1, 2)],
    "cheetah": [("HalfCheetah-v5", "SAC", 0, ["--agent", "tonic_trl.agents.SAC()", "--environment",
                                              "tonic_trl.envs.Gym('HalfCheetah-v5')",
                                              "--trainer", trainer(100000, 10000)], None)],
}


def command(arguments, seed):
    return [sys.executable, "-m", "tonic_trl.train", *arguments, "--seed", str(seed)]


# SB3's experiments: their default seeds, and whether SB3 is matched to Tonic's SAC.
SB3_EXPERIMENTS = {"cheetah-sb3": ((0,), False), "cheetah-sb3-matched": ((0, 1, 2, 3, 4), True)}


def run(root, experiment, seeds=None):
    os.makedirs(root, exist_ok=True)
    if experiment in SB3_EXPERIMENTS:
        default_seeds, matched = SB3_EXPERIMENTS[experiment]
        for seed in default_seeds if seeds is None else seeds:
            run_sb3(root, seed, steps=100000, epoch_steps=10000, matched=matched)
        return None
    for env_name, agent, seed, arguments, _ in EXPERIMENTS[experiment]:
        if seeds is not None and seed not in seeds:
            continue
        train(root, os.path.join(root, env_name, agent, str(seed)), command(arguments, seed),
              f"{env_name}-{agent}-{seed}.out")


def matched_sb3_sac(seed):
    """SB3 SAC as close to Tonic's default SAC as SB3 allows: fixed alpha 0.2, batch 100, 50
    gradient steps every 50 env steps from step 10k, uniform random actions until step 20k
    (SB3 ties the random phase to `learning_starts`, so the subclass extends it alone), and
    Tonic's 256x256 ReLU networks, lr 3e-4, gamma 0.99, tau 0.005 and 1e6 replay (SB3's
    defaults already). Not matched: Tonic's observation normalizer (SB3's VecNormalize would
    normalize at storage time, not at update time)."""
    import gymnasium
    from stable_baselines3 import SAC

    class MatchedSAC(SAC):
        def _sample_action(self, learning_starts, *args, **kwargs):
            return super()._sample_action(max(learning_starts, 20000), *args, **kwargs)

    return MatchedSAC("MlpPolicy", gymnasium.make("HalfCheetah-v5"), ent_coef=0.2, batch_size=100, train_freq=50,
                      gradient_steps=50, learning_starts=10000, seed=seed, verbose=0)


def run_sb3(root, seed, steps, epoch_steps, test_episodes=5, matched=False):
    """SB3 SAC, with its defaults (batch 256, 1 update per step from step 100, lr 3e-4, learned
    alpha) or `matched_sb3_sac`, tested like the Trainer: `test_episodes` deterministic
    episodes every `epoch_steps` on an env seeded apart; writes a log.csv with the same
    columns. A seed whose log.csv exists is skipped."""
    import gymnasium
    from stable_baselines3 import SAC

    path = os.path.join(root, "HalfCheetah-v5", "SB3-SAC-matched" if matched else "SB3-SAC", str(seed))
    if os.path.exists(os.path.join(path, "log.csv")):
        print(f"skip {path}: already trained", flush=True)
        return
    make_model = (lambda: matched_sb3_sac(seed)) if matched else (
        lambda: SAC("MlpPolicy", gymnasium.make("HalfCheetah-v5"), seed=seed, verbose=0))
    learn_and_log(make_model, "HalfCheetah-v5", path, seed, steps, epoch_steps, test_episodes)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("action", choices=("run",))
    parser.add_argument("experiment", choices=(*EXPERIMENTS, *SB3_EXPERIMENTS))
    parser.add_argument("--root", default="/tmp/sac_mpo_runs")
    parser.add_argument("--seeds", nargs="+", type=int, help="run only these seeds")
    args = parser.parse_args()
    run(args.root, args.experiment, args.seeds)


if __name__ == "__main__":
    main()
