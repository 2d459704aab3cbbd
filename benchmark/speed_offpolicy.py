"""TD3 speed on HalfCheetah-v5: tonic_trl next to Stable-Baselines3 and a hand-written loop.

    python benchmark/speed_offpolicy.py [--rounds 3] [--threads 1] [--systems tonic_trl,sb3,hand,tonic_default]

Matched workload (every system): actor and twin critics MLP(256, 256) ReLU, Adam 1e-3,
batch 256, one critic update per env step and one actor + target update every second
one (TD3 delay 2, tau 0.005, target noise 0.2 clipped to 0.5, exploration noise 0.1),
uniform random actions for the first 5,000 steps, a replay of 1e6. Speed = env steps per
second over the steady-state window 5,500 -> 7,000 env steps (acting, storing, sampling
and updates included), of wall-clock time and of the process's own CPU time (robust to
other jobs on a shared machine; with one thread the two agree on an idle one). Each system
runs in a fresh process, systems are interleaved (A B C A B C ...) and the medians over
rounds are reported with their ratios.

- tonic_trl: `TD3(replay=Buffer(batch_size=256, batch_iterations=50, steps_between_batches=50,
  steps_before_batches=5000), exploration=NormalActionNoise(start_steps=5000))` in
  `tonic_trl.Trainer` on `envs.Gym("HalfCheetah-v5")`: the same updates per env step,
  done in bursts (50 steps collected with fixed weights, then 50 updates), as Tonic does.
- sb3: `stable_baselines3.TD3` with train_freq=1, gradient_steps=1, policy_delay=2,
  net_arch [256, 256] (one update after every env step).
- hand: a CleanRL-style pure-torch loop (two critic modules, one Adam over both, default
  Adam, polyak by parameter loop, raw gymnasium env, updates after every env step).
- tonic_default: tonic_trl's TD3 with Tonic's own schedule (batch 100, 50 updates every 50
  steps), the same warm-up; not the same FLOPs, reported for reference.
"""

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time

WARMUP, START, END = 5000, 5500, 7000
BATCH, SIZE, LR, TAU, GAMMA = 256, int(1e6), 1e-3, 0.005, 0.99


def tonic_trl_system(batch_size=BATCH):
    import torch
    from tonic_trl import Trainer, explorations, replays, seeding
    from tonic_trl.agents import TD3
    from tonic_trl.envs import Gym

    env = Gym("HalfCheetah-v5")
    env.set_seed(0)
    agent = TD3(replay=replays.Buffer(size=SIZE, batch_size=batch_size, batch_iterations=50, steps_between_batches=50,
                                      steps_before_batches=WARMUP, checkpoint=False),
                exploration=explorations.NormalActionNoise(start_steps=WARMUP))
    torch.manual_seed(0)
    agent.initialize(env.observation_spec, env.action_spec, seed=seeding.agent_seed(0))
    trainer = Trainer(steps=END, epoch_steps=int(1e9), save_steps=int(1e9), test_episodes=0, show_progress=False)
    times = {}

    def clock(trainer, **_):
        for mark in (START, END):
            if trainer.steps >= mark and mark not in times:
                times[mark] = (trainer.steps, time.perf_counter(), time.process_time())

    trainer.register_hook("after_update", clock)
    with tempfile.TemporaryDirectory() as path:
        trainer.initialize(agent, env, None, None, path)
        trainer.run()
    env.close()
    return rates(times[START], times[END])


def rates(start, end):
    """Env steps per second of wall-clock time and of this process's CPU time (the second
    is robust to other jobs sharing the machine, with one thread)."""
    steps = end[0] - start[0]
    return {"wall": steps / (end[1] - start[1]), "cpu": steps / (end[2] - start[2])}


def sb3_system():
    import gymnasium
    import numpy as np
    from stable_baselines3 import TD3
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.noise import NormalActionNoise

    class Clock(BaseCallback):
        times = {}

        def _on_step(self):
            for mark in (START, END):
                if self.num_timesteps >= mark and mark not in self.times:
                    self.times[mark] = (self.num_timesteps, time.perf_counter(), time.process_time())
            return True

    env = gymnasium.make("HalfCheetah-v5")
    size = env.action_space.shape[0]
    model = TD3("MlpPolicy", env, learning_rate=LR, buffer_size=SIZE, learning_starts=WARMUP, batch_size=BATCH,
                tau=TAU, gamma=GAMMA, train_freq=1, gradient_steps=1, policy_delay=2, target_policy_noise=0.2,
                target_noise_clip=0.5, action_noise=NormalActionNoise(np.zeros(size), 0.1 * np.ones(size)),
                policy_kwargs=dict(net_arch=[256, 256]), seed=0, device="cpu", verbose=0)
    clock = Clock()
    model.learn(total_timesteps=END, callback=clock)
    return rates(clock.times[START], clock.times[END])


def hand_system():
    """CleanRL's td3_continuous_action.py update, on preallocated tensors."""
    import copy

    import gymnasium
    import numpy as np
    import torch
    from torch import nn
    from torch.nn import functional

    torch.manual_seed(0)
    env = gymnasium.make("HalfCheetah-v5")
    observation_size, action_size = env.observation_space.shape[0], env.action_space.shape[0]

    def mlp(inputs, outputs):
        return nn.Sequential(nn.Linear(inputs, 256), nn.ReLU(), nn.Linear(256, 256), nn.ReLU(), nn.Linear(256, outputs))

    actor = nn.Sequential(mlp(observation_size, action_size), nn.Tanh())
    qf1, qf2 = mlp(observation_size + action_size, 1), mlp(observation_size + action_size, 1)
    target_actor, qf1_target, qf2_target = copy.deepcopy(actor), copy.deepcopy(qf1), copy.deepcopy(qf2)
    q_optimizer = torch.optim.Adam(list(qf1.parameters()) + list(qf2.parameters()), lr=LR)
    actor_optimizer = torch.optim.Adam(actor.parameters(), lr=LR)
    observations = torch.zeros(SIZE, observation_size)
    next_observations = torch.zeros(SIZE, observation_size)
    actions = torch.zeros(SIZE, action_size)
    rewards, terminations = torch.zeros(SIZE, 1), torch.zeros(SIZE, 1)
    observation, _ = env.reset(seed=0)
    times = {}
    for step in range(END + 1):
        if step in (START, END):
            times[step] = (step, time.perf_counter(), time.process_time())
        if step < WARMUP:
            action = env.action_space.sample()
        else:
            with torch.no_grad():
                action = actor(torch.as_tensor(observation, dtype=torch.float32))
                action = (action + 0.1 * torch.randn_like(action)).clamp(-1, 1).numpy()
        next_observation, reward, terminated, truncated, _ = env.step(action)
        index = step % SIZE
        observations[index] = torch.as_tensor(observation)
        next_observations[index] = torch.as_tensor(next_observation)  # the true final one at a timeout
        actions[index] = torch.as_tensor(action)
        rewards[index], terminations[index] = float(reward), float(terminated)
        observation = next_observation
        if terminated or truncated:
            observation, _ = env.reset()
        if step >= WARMUP:
            sample = torch.randint(min(step + 1, SIZE), (BATCH,))
            o, a, r, o2, d = (observations[sample], actions[sample], rewards[sample], next_observations[sample],
                              terminations[sample])
            with torch.no_grad():
                noise = (torch.randn_like(a) * 0.2).clamp(-0.5, 0.5)
                next_actions = (target_actor(o2) + noise).clamp(-1, 1)
                next_inputs = torch.cat([o2, next_actions], 1)
                next_q = torch.min(qf1_target(next_inputs), qf2_target(next_inputs))
                targets = r + (1 - d) * GAMMA * next_q
            inputs = torch.cat([o, a], 1)
            q_loss = functional.mse_loss(qf1(inputs), targets) + functional.mse_loss(qf2(inputs), targets)
            q_optimizer.zero_grad()
            q_loss.backward()
            q_optimizer.step()
            if step % 2 == 0:
                actor_loss = -qf1(torch.cat([o, actor(o)], 1)).mean()
                actor_optimizer.zero_grad()
                actor_loss.backward()
                actor_optimizer.step()
                for network, target in ((actor, target_actor), (qf1, qf1_target), (qf2, qf2_target)):
                    for parameter, target_parameter in zip(network.parameters(), target.parameters()):
                        target_parameter.data.copy_(TAU * parameter.data + (1 - TAU) * target_parameter.data)
    return rates(times[START], times[END])


SYSTEMS = {"tonic_trl": tonic_trl_system, "sb3": sb3_system, "hand": hand_system,
           "tonic_default": lambda: tonic_trl_system(batch_size=100)}


def measure(system, threads):
    """One system in a fresh process with `threads` threads; returns its rates."""
    environment = dict(os.environ, OMP_NUM_THREADS=str(threads), MKL_NUM_THREADS=str(threads))
    output = subprocess.run([sys.executable, __file__, "--child", system, "--threads", str(threads)],
                            env=environment, capture_output=True, text=True, check=True).stdout
    return json.loads(output.strip().splitlines()[-1])


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--systems", default="tonic_trl,sb3,hand,tonic_default")
    parser.add_argument("--child")
    args = parser.parse_args()
    if args.child:
        import torch
        torch.set_num_threads(args.threads)
        print(json.dumps(SYSTEMS[args.child]()))
        return
    systems = args.systems.split(",")
    results = {system: [] for system in systems}
    for round_ in range(args.rounds):
        for system in systems:
            results[system].append(measure(system, args.threads))
            print(f"round {round_ + 1} {system}: {results[system][-1]['wall']:.1f} steps/s wall-clock, "
                  f"{results[system][-1]['cpu']:.1f} per CPU second", flush=True)
    print(f"\nthreads {args.threads}, {args.rounds} rounds, window {START}->{END} env steps, medians")
    print("| system | steps/s (wall) | vs sb3 | vs hand | steps per CPU s | vs sb3 | vs hand | rounds (wall / CPU) |")
    print("|---|---|---|---|---|---|---|---|")
    medians = {kind: {system: statistics.median(value[kind] for value in values) for system, values in results.items()}
               for kind in ("wall", "cpu")}
    for system in systems:
        cells = []
        for kind in ("wall", "cpu"):
            cells.append(f"{medians[kind][system]:.1f}")
            cells += [f"{medians[kind][system] / medians[kind][other]:.2f}" if other in results else ""
                      for other in ("sb3", "hand")]
        rounds = ", ".join(f"{value['wall']:.0f}/{value['cpu']:.0f}" for value in results[system])
        print(f"| {system} | " + " | ".join(cells) + f" | {rounds} |")


if __name__ == "__main__":
    main()
