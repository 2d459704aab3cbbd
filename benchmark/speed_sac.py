"""SAC speed in the matched workload, next to Stable-Baselines3 SAC and hand-written torch loops.

    nice -n 10 python benchmark/speed_sac.py --rounds 3 --threads 2 [--output benchmark/results/speed_sac.md]

Workload (reference/perf.md): HalfCheetah-v5, one env, actor and twin critics MLP(256, 256)
ReLU, batch 256, one gradient step (critic, actor, Polyak) per env step after 5000 uniform
random steps, alpha fixed at 0.2. Measured: env steps per second over the window of env
steps 5500 -> 7000, acting, replay and updates included. Every system runs in a fresh
process per round; rounds interleave the systems (A B C D, A B C D, ...); the table gives
medians and ratios.

Systems:
- tonic_trl: `agents.SAC` through `tonic_trl.Trainer` (collector, replay, logger-free),
  with Tonic's schedule at batch 256: 50 batches every 50 steps (same FLOPs per step).
- sb3: Stable-Baselines3 SAC, train_freq 1, gradient_steps 1, ent_coef 0.2.
- hand: a hand-written pure-torch loop as most people write it (CleanRL style): two
  critics, one default Adam over both, gymnasium directly, preallocated tensor replay.
- hand-fused: the same with the critics as one batched ensemble (baddbmm), Adam(fused=True)
  and a foreach Polyak update.
"""

import argparse
import copy
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time

import torch
from torch import nn

WARM_UP, START, END, BATCH, ALPHA, GAMMA, TAU, LR = 5000, 5500, 7000, 256, 0.2, 0.99, 0.005, 3e-4


def tonic_trl_sac():
    from tonic_trl import Trainer, agents, explorations, replays, seeding
    from tonic_trl.envs import Gym

    env = Gym("HalfCheetah-v5")
    seeding.seed_globals(0)
    env.set_seed(0)
    agent = agents.SAC(replay=replays.Buffer(batch_size=BATCH, steps_before_batches=WARM_UP),
                       exploration=explorations.NoActionNoise(start_steps=WARM_UP))
    agent.initialize(env.observation_spec, env.action_spec, seed=0)
    trainer = Trainer(steps=END, epoch_steps=10 ** 9, save_steps=10 ** 9, test_episodes=0, show_progress=False)
    marks = {}

    def after_update(trainer, metrics):
        if trainer.steps in (START, END):
            marks[trainer.steps] = time.perf_counter()

    trainer.register_hook("after_update", after_update)
    with tempfile.TemporaryDirectory() as path:
        trainer.initialize(agent, env, None, None, path)
        trainer.run()
    env.close()
    return (END - START) / (marks[END] - marks[START])


def sb3_sac():
    import gymnasium
    from stable_baselines3 import SAC
    from stable_baselines3.common.callbacks import BaseCallback

    marks = {}

    class Clock(BaseCallback):
        def _on_step(self):
            if self.num_timesteps in (START, END):
                marks[self.num_timesteps] = time.perf_counter()
            return self.num_timesteps < END

    model = SAC("MlpPolicy", gymnasium.make("HalfCheetah-v5"), batch_size=BATCH, learning_starts=WARM_UP,
                train_freq=1, gradient_steps=1, ent_coef=ALPHA, learning_rate=LR, seed=0,
                policy_kwargs=dict(net_arch=[256, 256]))
    model.learn(END + 10, callback=Clock())
    return (END - START) / (marks[END] - marks[START])


# ---------------------------------------------------------------------------
# Hand-written pure torch


def mlp(in_size, out_size):
    return nn.Sequential(nn.Linear(in_size, 256), nn.ReLU(), nn.Linear(256, 256), nn.ReLU(), nn.Linear(256, out_size))


class Critics(nn.Module):
    """Two critics MLP(256, 256) as one batched module: weights [2, in, out], one baddbmm per layer."""

    def __init__(self, in_size):
        super().__init__()
        members = [mlp(in_size, 1), mlp(in_size, 1)]  # each with PyTorch's default init
        self.weights = nn.ParameterList([nn.Parameter(torch.stack([m[i].weight.detach().t() for m in members]))
                                         for i in (0, 2, 4)])
        self.biases = nn.ParameterList([nn.Parameter(torch.stack([m[i].bias.detach()[None] for m in members]))
                                        for i in (0, 2, 4)])

    def forward(self, observations, actions):
        x = torch.cat([observations, actions], -1).expand(2, -1, -1)
        for index, (weight, bias) in enumerate(zip(self.weights, self.biases)):
            x = torch.baddbmm(bias, x, weight)
            if index < 2:
                x = torch.relu(x)
        return x[..., 0]  # [2, B]


class TwoCritics(nn.Module):
    def __init__(self, in_size):
        super().__init__()
        self.q1, self.q2 = mlp(in_size, 1), mlp(in_size, 1)

    def forward(self, observations, actions):
        x = torch.cat([observations, actions], -1)
        return torch.stack([self.q1(x)[..., 0], self.q2(x)[..., 0]])


def hand_written(fused):
    import gymnasium
    import numpy as np

    torch.manual_seed(0)
    env = gymnasium.make("HalfCheetah-v5")
    observation, _ = env.reset(seed=0)
    observation_size, action_size = env.observation_space.shape[0], env.action_space.shape[0]
    actor = mlp(observation_size, 2 * action_size)
    critics = (Critics if fused else TwoCritics)(observation_size + action_size)
    target = copy.deepcopy(critics).requires_grad_(False)
    actor_optimizer = torch.optim.Adam(actor.parameters(), lr=LR, fused=fused or None)
    critic_optimizer = torch.optim.Adam(critics.parameters(), lr=LR, fused=fused or None)
    online_parameters, target_parameters = list(critics.parameters()), list(target.parameters())
    size = END + 1
    observations, next_observations = torch.zeros(size, observation_size), torch.zeros(size, observation_size)
    actions, rewards, terminals = torch.zeros(size, action_size), torch.zeros(size), torch.zeros(size)

    def sample(obs):
        loc, scale = actor(obs).chunk(2, -1)
        scale = nn.functional.softplus(scale).clamp(1e-4, 1)
        noise = torch.randn_like(loc)
        action = torch.tanh(loc + scale * noise)
        log_prob = (-0.5 * noise ** 2 - scale.log() - 0.9189385 - torch.log(1 - action ** 2 + 1e-6)).sum(-1)
        return action, log_prob

    def update():
        index = torch.randint(step, (BATCH,))
        obs, act, next_obs = observations[index], actions[index], next_observations[index]
        with torch.no_grad():
            next_action, next_log_prob = sample(next_obs)
            next_value = target(next_obs, next_action).min(0).values - ALPHA * next_log_prob
            y = rewards[index] + GAMMA * (1 - terminals[index]) * next_value
        critic_loss = ((critics(obs, act) - y) ** 2).mean(-1).sum()
        critic_optimizer.zero_grad()
        critic_loss.backward()
        critic_optimizer.step()
        action, log_prob = sample(obs)
        actor_loss = (ALPHA * log_prob - critics(obs, action).min(0).values).mean()
        actor_optimizer.zero_grad()
        actor_loss.backward()
        actor_optimizer.step()
        with torch.no_grad():
            if fused:
                torch._foreach_lerp_(target_parameters, online_parameters, TAU)
            else:
                for online, old in zip(online_parameters, target_parameters):
                    old.data.copy_(TAU * online.data + (1 - TAU) * old.data)

    marks = {}
    for step in range(END):
        if step < WARM_UP:
            action = np.random.uniform(-1, 1, action_size).astype(np.float32)
        else:
            with torch.no_grad():
                action = sample(torch.as_tensor(observation, dtype=torch.float32)[None])[0][0].numpy()
        next_observation, reward, terminated, truncated, _ = env.step(action)
        observations[step] = torch.as_tensor(observation)
        actions[step] = torch.as_tensor(action)
        next_observations[step] = torch.as_tensor(next_observation)
        rewards[step], terminals[step] = float(reward), float(terminated)
        observation = env.reset()[0] if terminated or truncated else next_observation
        if step + 1 > WARM_UP:
            update()
        if step + 1 in (START, END):
            marks[step + 1] = time.perf_counter()
    return (END - START) / (marks[END] - marks[START])


SYSTEMS = {"tonic_trl": tonic_trl_sac, "sb3": sb3_sac, "hand": lambda: hand_written(False),
           "hand-fused": lambda: hand_written(True)}


def measure(system, threads):
    os.environ["OMP_NUM_THREADS"] = os.environ["MKL_NUM_THREADS"] = str(threads)
    torch.set_num_threads(threads)
    print(json.dumps({"system": system, "threads": threads, "steps_per_second": SYSTEMS[system]()}))


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--system", choices=SYSTEMS, help="measure one system in this process")
    parser.add_argument("--systems", nargs="+", default=list(SYSTEMS))
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--output")
    args = parser.parse_args()
    if args.system:
        return measure(args.system, args.threads)
    results = {system: [] for system in args.systems}
    environment = dict(os.environ, OMP_NUM_THREADS=str(args.threads), MKL_NUM_THREADS=str(args.threads))
    for round_ in range(args.rounds):
        for system in args.systems:
            output = subprocess.run([sys.executable, __file__, "--system", system, "--threads", str(args.threads)],
                                    env=environment, check=True, capture_output=True, text=True).stdout
            results[system].append(json.loads(output.strip().splitlines()[-1])["steps_per_second"])
            print(f"round {round_} {system}: {results[system][-1]:.1f} steps/s", flush=True)
    medians = {system: statistics.median(values) for system, values in results.items()}
    others = [other for other in ("sb3", "hand", "hand-fused") if other in medians]
    lines = [f"| system | steps/s, {args.threads} thread(s): median of {args.rounds} rounds | rounds | "
             + " | ".join(f"vs {other}: ratio of medians (median of per-round ratios)" for other in others) + " |",
             "|---|---|---|" + "---|" * len(others)]
    for system, median in medians.items():
        paired = {other: statistics.median(a / b for a, b in zip(results[system], results[other])) for other in others}
        ratios = " | ".join(f"{median / medians[other]:.2f} ({paired[other]:.2f})" for other in others)
        lines.append(f"| {system} | {median:.1f} | {', '.join(f'{v:.1f}' for v in results[system])} | {ratios} |")
    print("\n".join(lines))
    if args.output:
        with open(args.output, "a") as file:
            file.write("\n".join(lines) + "\n\n")


if __name__ == "__main__":
    main()
