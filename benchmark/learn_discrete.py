"""Discrete actions and Q-learning: SB3's side-by-side runs and the report.

tonic_trl's runs go through benchmark/sweep.py (the commands are in the report); this
script runs SB3's DQN and PPO on CartPole-v1 with the same budget and seeds, tested like
the Trainer (5 episodes every 10000 steps on a test env seeded apart: greedy for DQN,
sampled for PPO, as tonic_trl tests them), and writes benchmark/results/learning_discrete.md.

    nice -n 10 python benchmark/learn_discrete.py sb3 DQN --seeds 0 1 2
    python benchmark/learn_discrete.py report
"""

import argparse
import csv
import os
import statistics

from sb3_runs import learn_and_log

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "data")
TRAINER = "tonic_trl.Trainer(steps={steps}, epoch_steps={epoch}, save_steps={steps}, show_progress=False)"
SWEEP = ("nice -n 10 python -m benchmark.sweep --agents {agent} --environments {env} --seeds 0-2 "
         "--trainer \"{trainer}\" --root benchmark/data --workers 1 --threads 1")
# (env, agent folder, steps, epoch steps, target)
RUNS = [("CartPole-v1", "PPO", 100000, 10000, 475), ("CartPole-v1", "SB3-PPO", 100000, 10000, 475),
        ("CartPole-v1", "DQN", 100000, 10000, 475), ("CartPole-v1", "SB3-DQN", 100000, 10000, 475),
        ("Pendulum-v1", "DecQN", 30000, 5000, -250),
        # The expensive two (left to a quieter machine), and D4PG's runs next to DecQN's.
        ("LunarLander-v3", "PPO", 1000000, 20000, 200), ("LunarLander-v3", "PPO-gamma0.999", 1000000, 20000, 200),
        ("cartpole-swingup", "DecQN", 150000, 10000, 700), ("cartpole-swingup", "D4PG", 150000, 10000, 700)]
# Labelled variants: the sweep's "label=expression" (the RL Zoo's LunarLander discount and lambda).
VARIANTS = {"PPO-gamma0.999": "tonic_trl.agents.PPO(replay=tonic_trl.replays.Segment(discount_factor=0.999, "
                              "trace_decay=0.98))"}


NOTES = [
    "- Host: 2 cores shared with three other engineers' jobs (load average 4-9); each run alone among "
    "this benchmark's runs, `nice -n 10`, one torch thread. Minutes are wall-clock under that load.",
    "- PPO is `agents.PPO()` unchanged (Tonic's defaults: 4096-step segments, 80 iterations, KL stop 0.015), "
    "with the categorical head `default_model` picks from the spec: 3/3 seeds at 500 from 61k steps on. "
    "SB3's PPO with the zoo's tuned CartPole-v1 settings (8 envs x 32 steps, 20 epochs, linear schedules) "
    "gets there sooner (20k-30k steps); Tonic's schedule makes only 24 updates in 100k steps.",
    "- DQN: every seed reaches >= 475 at some epoch within 100k (3/3: at 100k, 80k and 50k), so the issue's "
    "target (2 seeds) is met by that reading; but the greedy policy is unstable and only 1/3 is above 475 "
    "at the last epoch (final 488.4, 99.6, 100.8). SB3's DQN with the very same zoo hyperparameters "
    "collapses the same way (finals 500.0, 17.0, 91.8), so this is the configuration's behaviour, not a "
    "tonic_trl bug as far as these runs tell. Not tried (no time): a slower epsilon/lr or Polyak targets.",
    "- DecQN (3 bins, 3-step returns, epsilon 0.1, Tonic's Buffer schedule with 10k uniform warm-up steps, "
    "squared error): 3/3 seeds above -250 at the first test after the warm-up (15k), final mean -125.3.",
    "- The PPO logs were re-run with the final code (test scores identical to the sweep's first runs, "
    "which logged index actions' statistics before the trainer counted one store per env step).",
    "- PPO on LunarLander-v3 with Tonic's defaults (gamma 0.99, lambda 0.97) reaches 200 within 1M steps on "
    "2 of 3 seeds (best 186.6, 201.1, 248.3) and ends at 172.0 on average: its episodes are long "
    "(seed 0's training episodes last about 650 steps at 1M), the lander hovering, which gamma 0.99 "
    "barely penalizes. With the RL Zoo's LunarLander discount and lambda (gamma 0.999, lambda 0.98: "
    "`Segment(discount_factor=0.999, trace_decay=0.98)`, everything else Tonic's), the PPO-gamma0.999 "
    "row, every seed reaches 200 (first at 164k, 553k and 287k steps) and the final mean is 230.2. The last epoch of these runs ends at 1,003,520 steps (whole 4,096-step "
    "segments); the table counts epochs up to 1M only.",
    "- DecQN on cartpole-swingup: 3/3 seeds above 700 from 30k-50k steps, final 808.5 on average, next to "
    "D4PG's seeds with Tonic's defaults (one of which saturates, the failure benchmark/results/parity.md "
    "explains).",
    "- The LunarLander-v3 and cartpole-swingup DecQN runs ran at commit 4e2b879 (a frozen copy), with "
    "the 2-core host shared by three engineers (load average 5-9); 4e2b879's 3,000-step logs equal "
    "those of later commits (the identity checks in the commit messages).",
]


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


def scores(path):
    with open(os.path.join(path, "log.csv")) as file:
        return [(int(float(row["train/steps"])), float(row["test/episode_score/mean"]), float(row["train/seconds"]))
                for row in csv.DictReader(file)]


KEPT = "## Dictionary observations"


def report(output):
    lines = ["# Learning: discrete actions, Q-learning and dictionary observations (issue 16)", "",
             "Test score: the mean of 5 test episodes at the end of each epoch (tonic_trl: greedy for DQN and "
             "DecQN, sampled for PPO, as Tonic tests on-policy agents; SB3 the same). Runs one at a time, one "
             "thread, `nice -n 10`, on the shared 2-core CPU host (so minutes are only indicative).", "",
             "| env | agent | budget | target | seeds reaching it | first epoch at target (per seed) | "
             "best (per seed) | final (per seed) | final mean ± std | minutes per run |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    curves = []
    for env, agent, steps, epoch, target in RUNS:
        runs = {}
        for seed in range(5):
            path = os.path.join(ROOT, env, agent, str(seed))
            if os.path.exists(os.path.join(path, "log.csv")):
                runs[seed] = [row for row in scores(path) if row[0] <= steps]
        if not runs:
            lines.append(f"| {env} | {agent} | {steps} | {target} | not run | | | | | |")
            continue
        first = [next((s for s, score, _ in rows if score >= target), None) for rows in runs.values()]
        finals = [rows[-1][1] for rows in runs.values()]
        spread = statistics.pstdev(finals) if len(finals) > 1 else 0.0
        lines.append(
            f"| {env} | {agent} | {steps} | {target} | {sum(f is not None for f in first)}/{len(runs)} | "
            f"{', '.join('-' if f is None else str(f) for f in first)} | "
            f"{', '.join(f'{max(score for _, score, _ in rows):.1f}' for rows in runs.values())} | "
            f"{', '.join(f'{final:.1f}' for final in finals)} | {statistics.mean(finals):.1f} ± {spread:.1f} | "
            f"{statistics.mean(rows[-1][2] for rows in runs.values()) / 60:.1f} |")
        curves += ["", f"### {env}, {agent}", "", "| steps | " + " | ".join(f"seed {s}" for s in runs) + " |",
                   "|---|" + "---|" * len(runs)]
        for index, (step, _, _) in enumerate(next(iter(runs.values()))):
            cells = [f"{rows[index][1]:.1f}" if index < len(rows) else "" for rows in runs.values()]
            curves.append(f"| {step} | " + " | ".join(cells) + " |")
    lines += ["", "## Notes", ""] + NOTES + ["", "## Commands", "", "```"]
    for env, agent, steps, epoch, _ in RUNS:
        if agent == "D4PG":
            continue  # from the parity runs
        if agent.startswith("SB3-"):
            lines.append(f"nice -n 10 python benchmark/learn_discrete.py sb3 {agent[4:]} --seeds 0 1 2")
        else:
            label = f'"{agent}={VARIANTS[agent]}"' if agent in VARIANTS else agent
            lines.append(SWEEP.format(agent=label, env=env, trainer=TRAINER.format(steps=steps, epoch=epoch)))
    lines += ["python benchmark/learn_discrete.py report", "```", "", "## Curves"] + curves
    kept = ""  # the hand-written dictionary-observations section, after the generated ones
    if os.path.exists(output):
        with open(output) as file:
            text = file.read()
        if KEPT in text:
            kept = "\n" + text[text.index(KEPT):]
    temporary = output + ".tmp"
    with open(temporary, "w") as file:
        file.write("\n".join(lines) + "\n" + kept)
    os.replace(temporary, output)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("action", choices=("sb3", "report"))
    parser.add_argument("agent", nargs="?", choices=("DQN", "PPO"))
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    parser.add_argument("--output", default=os.path.join(os.path.dirname(ROOT), "results", "learning_discrete.md"))
    args = parser.parse_args()
    if args.action == "sb3":
        for seed in args.seeds:
            run_sb3(args.agent, seed)
    else:
        report(args.output)


if __name__ == "__main__":
    main()
