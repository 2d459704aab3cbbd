"""PPO speed on HalfCheetah-v5: env steps/s of 3 Tonic segments (3 x 4096 steps, updates
included) for tonic_trl's PPO, Stable-Baselines3's PPO on the same workload, and a
hand-written pure-torch PPO loop.

    nice -n 10 python benchmark/speed_ppo.py [--segments 3] [--rounds 3] [--output FILE] [--other PATH]

Systems (all on one thread, torch.set_num_threads(1)):
- tonic_trl: `tonic_trl.agents.PPO()` (Tonic's defaults: 80 full-batch iterations, the
  actor stops once its approximate KL passes 0.015, the critic goes on to 80), driven by
  `tonic_trl.Trainer` (collector included, no tests, one checkpoint at the end).
- tonic_trl-80: the same with kl_threshold=inf, so 80 actor + 80 critic steps per segment:
  the arithmetic SB3 does below.
- sb3: Stable-Baselines3 PPO with n_steps=4096, batch_size=4096 (full batch), n_epochs=80,
  (64, 64) tanh for pi and vf, lr 3e-4, gamma 0.99, lambda 0.97, clip 0.2, no entropy,
  target_kl=None, max_grad_norm=1e9 (it always clips; this makes the clip a no-op).
- pure_torch: a hand-written loop with tonic_trl's workload (same networks, MeanStd
  normalization, partial-episode bootstrapping, two Adams, the KL stop) on raw gymnasium.

- tonic_trl-80-other (with `--other PATH`): tonic_trl-80 run from another checkout (e.g. the
  code before a change), for paired before/after ratios.
- tonic_trl-80-fast-off, tonic_trl-80-without-{calls,adam,collector,env}: tonic_trl-80 with
  the fast layer off (`TONIC_TRL_FAST=0`) or without one of its tricks
  (`TONIC_TRL_FAST_WITHOUT=calls` ...): what the layer and each trick buy.

Each measurement runs in a fresh process; the systems are interleaved (A B C D D C B A
...) and the table shows medians over rounds, so machine noise hits all of them alike. Wall
clock and the process's CPU time are both reported (the CPU time is less sensitive to other
jobs on a shared host), with the per-round ratios of each pair.
"""

import argparse
import json
import math
import os
import statistics
import subprocess
import sys
import tempfile
import time

SEGMENT = 4096
SYSTEMS = ("tonic_trl", "tonic_trl-80", "sb3", "pure_torch")
OTHER = "tonic_trl-80-other"  # tonic_trl-80 run from the checkout given with --other
LAYER = {"tonic_trl-80-fast-off": {"TONIC_TRL_FAST": "0"},  # tonic_trl-80, the fast layer off or in part
         "tonic_trl-80-without-calls": {"TONIC_TRL_FAST_WITHOUT": "calls"},
         "tonic_trl-80-without-adam": {"TONIC_TRL_FAST_WITHOUT": "adam"},
         "tonic_trl-80-without-collector": {"TONIC_TRL_FAST_WITHOUT": "collector"},
         "tonic_trl-80-without-env": {"TONIC_TRL_FAST_WITHOUT": "env"}}


def steady(result):
    """Env steps/s after the first segment (its compile, if any, and warm-up left out), from
    the segments' start times `starts` (and the end) in `result`."""
    starts = result["starts"]
    return (len(starts) - 2) * SEGMENT / (starts[-1] - starts[1]) if len(starts) > 2 else float("nan")


def measure_tonic_trl(segments, seed, kl_threshold=0.015, device="cpu", compile=False, on_device=None):
    """`on_device`: None, the agent's defaults (the host reads on the CPU, the device paths on
    CUDA); True or False sets both of PPO's (`stop_on_device`, `skip_on_device`)."""
    import torch

    import tonic_trl
    from tonic_trl import losses
    from tonic_trl.envs import Gym, distribute

    env = distribute(lambda: Gym("HalfCheetah-v5"))
    env.set_seed(seed)
    agent = tonic_trl.agents.PPO(
        loss=lambda actor, critic: losses.ClippedRatioLoss(actor, critic, kl_threshold=kl_threshold),
        device=device, compile=compile,
        **({} if on_device is None else {"stop_on_device": on_device, "skip_on_device": on_device}))
    agent.initialize(env.observation_spec, env.action_spec, seed=seed)
    trainer = tonic_trl.Trainer(steps=segments * SEGMENT, epoch_steps=10 ** 9, save_steps=10 ** 9,
                                test_episodes=0, show_progress=False)
    marks, iterations = [], []
    cpu_marks = []  # the process's CPU time at the same marks (robust to other jobs on a shared host)
    trainer.register_hook("after_collect", lambda trainer, batch: (
        marks.append(("collect", time.perf_counter())), cpu_marks.append(time.process_time()))[0])
    trainer.register_hook("after_update", lambda trainer, metrics: (
        marks.append(("update", time.perf_counter())), cpu_marks.append(time.process_time()),
        iterations.append(int(metrics["actor/iterations"])))[0])
    with tempfile.TemporaryDirectory() as path:
        trainer.initialize(agent, env, None, None, path=path)
        start, cpu_start = time.perf_counter(), time.process_time()
        trainer.run()
        seconds, cpu = time.perf_counter() - start, time.process_time() - cpu_start
    env.close()
    times = [start] + [mark for _, mark in marks]
    collect = sum(times[i + 1] - times[i] for i in range(0, len(times) - 1, 2))
    cpu_times = [cpu_start] + cpu_marks
    collect_cpu = sum(cpu_times[i + 1] - cpu_times[i] for i in range(0, len(cpu_times) - 1, 2))
    return dict(steps=trainer.steps, seconds=seconds, collect=collect, update=seconds - collect,
                cpu=cpu, collect_cpu=collect_cpu,
                actor_iterations=iterations, torch=torch.__version__, starts=times[::2])


def measure_sb3(segments, seed, device="cpu"):
    import gymnasium
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback

    class Clock(BaseCallback):
        def __init__(self):
            super().__init__()
            self.collect, self.started, self.starts = 0.0, None, []
            self.collect_cpu, self.started_cpu = 0.0, None

        def _on_rollout_start(self):
            self.started, self.started_cpu = time.perf_counter(), time.process_time()
            self.starts.append(self.started)

        def _on_rollout_end(self):
            self.collect += time.perf_counter() - self.started
            self.collect_cpu += time.process_time() - self.started_cpu

        def _on_step(self):
            return True

    model = PPO("MlpPolicy", gymnasium.make("HalfCheetah-v5"), n_steps=SEGMENT, batch_size=SEGMENT, n_epochs=80,
                learning_rate=3e-4, gamma=0.99, gae_lambda=0.97, clip_range=0.2, ent_coef=0.0,
                max_grad_norm=1e9, target_kl=None, device=device, seed=seed, verbose=0,
                policy_kwargs=dict(net_arch=dict(pi=[64, 64], vf=[64, 64]), activation_fn=torch.nn.Tanh))
    clock = Clock()
    start, cpu_start = time.perf_counter(), time.process_time()
    model.learn(total_timesteps=segments * SEGMENT, callback=clock)
    seconds, cpu = time.perf_counter() - start, time.process_time() - cpu_start
    return dict(steps=model.num_timesteps, seconds=seconds, collect=clock.collect, update=seconds - clock.collect,
                cpu=cpu, collect_cpu=clock.collect_cpu,
                actor_iterations=[80] * segments, starts=clock.starts[:segments] + [start + seconds])


def measure_pure_torch(segments, seed, device="cpu"):
    """PPO as tonic_trl runs it, written out with torch and gymnasium only; the networks, the
    segment's tensors and the normalizer on `device` (the default device while it runs)."""
    import torch
    with torch.device(device):
        return _pure_torch(segments, seed, device)


def _pure_torch(segments, seed, device):
    import gymnasium
    import numpy as np
    import torch
    from torch import nn

    torch.manual_seed(seed)
    env = gymnasium.make("HalfCheetah-v5")
    observation_size, action_size = env.observation_space.shape[0], env.action_space.shape[0]

    def mlp(out_size):
        return nn.Sequential(nn.Linear(observation_size, 64), nn.Tanh(), nn.Linear(64, 64), nn.Tanh(),
                             nn.Linear(64, out_size))

    actor_torso, critic = mlp(action_size), mlp(1)
    log_scale = nn.Parameter(torch.zeros(action_size))
    actor_optimizer = torch.optim.Adam([*actor_torso.parameters(), log_scale], lr=3e-4, fused=True)
    critic_optimizer = torch.optim.Adam(critic.parameters(), lr=1e-3, fused=True)
    mean, std = torch.zeros(observation_size), torch.ones(observation_size)
    count, total, total_square = 0, np.zeros(observation_size), np.zeros(observation_size)
    log_sqrt_2pi = 0.5 * math.log(2 * math.pi)

    def actor(observations):
        loc = torch.tanh(actor_torso((observations - mean) / std))
        return loc, (nn.functional.softplus(log_scale) + 1e-8).clamp(1e-4, 1).expand_as(loc)

    def log_prob(actions, loc, scale):
        return (-0.5 * ((actions - loc) / scale).square() - scale.log() - log_sqrt_2pi).sum(-1)

    buffers = {key: np.zeros((SEGMENT, size), np.float32) for key, size in (
        ("observations", observation_size), ("next_observations", observation_size), ("actions", action_size))}
    rewards, log_probs = np.zeros(SEGMENT, np.float32), np.zeros(SEGMENT, np.float32)
    terminations, resets = np.zeros(SEGMENT, bool), np.zeros(SEGMENT, bool)
    observation, _ = env.reset(seed=seed)
    iterations, starts = [], []
    start, collect = time.perf_counter(), 0.0
    cpu_start, collect_cpu = time.process_time(), 0.0
    for _ in range(segments):
        collect_start, collect_cpu_start = time.perf_counter(), time.process_time()
        starts.append(collect_start)
        for t in range(SEGMENT):
            with torch.no_grad():
                loc, scale = actor(torch.as_tensor(observation, dtype=torch.float32))
                action = loc + scale * torch.randn(action_size)
                log_probs[t] = log_prob(action, loc, scale).item()
            action = action.cpu().numpy()
            next_observation, rewards[t], terminations[t], truncated, _ = env.step(np.clip(action, -1, 1))
            resets[t] = terminations[t] or truncated
            buffers["observations"][t], buffers["actions"][t] = observation, action
            buffers["next_observations"][t] = next_observation
            observation = env.reset()[0] if resets[t] else next_observation
        collect += time.perf_counter() - collect_start
        collect_cpu += time.process_time() - collect_cpu_start

        observations = torch.from_numpy(buffers["observations"]).to(device)
        actions, old_log_probs = torch.from_numpy(buffers["actions"]).to(device), torch.from_numpy(log_probs).to(device)
        with torch.no_grad():
            values = critic((observations - mean) / std)[:, 0].cpu().numpy()
            next_observations = torch.from_numpy(buffers["next_observations"]).to(device)
            next_values = critic((next_observations - mean) / std)[:, 0].cpu().numpy()
        returns, following = np.zeros(SEGMENT, np.float32), next_values[-1]
        for t in reversed(range(SEGMENT)):  # lambda-returns, timeouts bootstrapped
            bootstrap = 0.0 if terminations[t] else (
                next_values[t] if resets[t] else 0.03 * next_values[t] + 0.97 * following)
            returns[t] = following = rewards[t] + 0.99 * bootstrap
        advantages = returns - values
        advantages = torch.from_numpy((advantages - advantages.mean()) / advantages.std()).to(device)
        returns = torch.from_numpy(returns).to(device)[:, None]

        train_actor, actor_iterations = True, 0
        for _ in range(80):
            if train_actor:
                loc, scale = actor(observations)
                new_log_probs = log_prob(actions, loc, scale)
                ratios = torch.exp(new_log_probs - old_log_probs)
                loss = -torch.min(ratios * advantages, ratios.clamp(0.8, 1.2) * advantages).mean()
                actor_optimizer.zero_grad()
                loss.backward()
                actor_optimizer.step()
                actor_iterations += 1
                train_actor = not bool((old_log_probs - new_log_probs.detach()).mean() > 0.015)
            critic_loss = (critic((observations - mean) / std) - returns).square().mean()
            critic_optimizer.zero_grad()
            critic_loss.backward()
            critic_optimizer.step()
        iterations.append(actor_iterations)

        batch = buffers["observations"].astype(np.float64)  # MeanStd, updated after the update
        total, total_square, count = total + batch.sum(0), total_square + np.square(batch).sum(0), count + SEGMENT
        mean = torch.as_tensor(total / count, dtype=torch.float32)
        std = torch.as_tensor(np.maximum(np.sqrt(np.maximum(total_square / count - (total / count) ** 2, 0)),
                                         1e-2), dtype=torch.float32)
    seconds, cpu = time.perf_counter() - start, time.process_time() - cpu_start
    return dict(steps=segments * SEGMENT, seconds=seconds, collect=collect, update=seconds - collect,
                cpu=cpu, collect_cpu=collect_cpu,
                actor_iterations=iterations, starts=starts + [start + seconds])


def measure(system, segments, seed):
    import torch
    torch.set_num_threads(1)
    if system == "tonic_trl":
        return measure_tonic_trl(segments, seed)
    if system == "tonic_trl-80":
        return measure_tonic_trl(segments, seed, kl_threshold=float("inf"))
    if system == "sb3":
        return measure_sb3(segments, seed)
    return measure_pure_torch(segments, seed)


def machine():
    import platform

    import stable_baselines3
    import torch
    import torchrl
    model = next((line.split(":", 1)[1].strip() for line in open("/proc/cpuinfo") if line.startswith("model name")),
                 platform.processor())
    return (f"{os.cpu_count()} CPU cores ({model}), Python {platform.python_version()}, torch {torch.__version__}, "
            f"torchrl {torchrl.__version__}, stable-baselines3 {stable_baselines3.__version__}")


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--segments", type=int, default=3)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--systems", nargs="+", default=list(SYSTEMS), choices=SYSTEMS + (OTHER, *LAYER))
    parser.add_argument("--other", help=f"a tonic_trl checkout run as the system {OTHER} (tonic_trl-80's "
                                        "workload with that code), for paired before/after ratios")
    parser.add_argument("--output", help="also write the markdown table here")
    parser.add_argument("--one", choices=SYSTEMS, help=argparse.SUPPRESS)  # a single measurement
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    if args.one:
        print(json.dumps(measure(args.one, args.segments, args.seed)))
        return
    if args.other and OTHER not in args.systems:
        args.systems.append(OTHER)
    if OTHER in args.systems and not args.other:
        parser.error(f"{OTHER} needs --other PATH")

    environment = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
    environment.pop("TONIC_TRL_FAST", None), environment.pop("TONIC_TRL_FAST_WITHOUT", None)
    results = {system: [] for system in args.systems}
    for round_index in range(args.rounds):
        # The order alternates between rounds, so that no system always runs after the same one.
        for system in args.systems if round_index % 2 == 0 else args.systems[::-1]:
            one, env = system, environment
            if system == OTHER:
                # The checkout goes first on PYTHONPATH; the rest stays (e.g. pinned simulator versions).
                path = os.pathsep.join([os.path.abspath(args.other), *filter(None, [environment.get("PYTHONPATH")])])
                one, env = "tonic_trl-80", dict(environment, PYTHONPATH=path)
            elif system in LAYER:
                one, env = "tonic_trl-80", dict(environment, **LAYER[system])
            output = subprocess.run([sys.executable, __file__, "--one", one, "--segments", str(args.segments),
                                     "--seed", str(round_index)], env=env, check=True,
                                    capture_output=True, text=True).stdout
            result = json.loads(output.strip().splitlines()[-1])
            results[system].append(result)
            print(f"round {round_index} {system}: {result['steps'] / result['seconds']:.0f} steps/s, "
                  f"{result['steps'] / result['cpu']:.0f} per CPU s (collect {result['collect']:.2f} s, "
                  f"CPU {result['collect_cpu']:.2f} s; update {result['update']:.2f} s; "
                  f"actor iterations {result['actor_iterations']})", flush=True)

    def median(system, key):
        return statistics.median(result[key] for result in results[system])

    rates = {system: statistics.median(r["steps"] / r["seconds"] for r in results[system]) for system in results}
    cpu_rates = {system: statistics.median(r["steps"] / r["cpu"] for r in results[system]) for system in results}
    references = [system for system in ("sb3", "pure_torch", OTHER, *LAYER) if system in rates]
    lines = ["| system | env steps/s | " + " | ".join(f"vs {other}" for other in references)
             + " | steps per CPU s | " + " | ".join(f"vs {other}" for other in references)
             + " | collect s | collect CPU s | update s | actor iterations per update |",
             "|---" * (7 + 2 * len(references)) + "|"]
    for system in args.systems:
        iterations = [i for r in results[system] for i in r["actor_iterations"]]
        versus = " | ".join(f"{rates[system] / rates[other]:.2f}" for other in references)
        cpu_versus = " | ".join(f"{cpu_rates[system] / cpu_rates[other]:.2f}" for other in references)
        lines.append(f"| {system} | {rates[system]:.0f} | {versus} | {cpu_rates[system]:.0f} | {cpu_versus} | "
                     f"{median(system, 'collect'):.2f} | {median(system, 'collect_cpu'):.2f} | "
                     f"{median(system, 'update'):.2f} | {statistics.mean(iterations):.1f} |")
    # Per-round ratios of the same round's measurements (a pair is what the host's load hits alike).
    lines += ["", "Per-round ratios (wall-clock end to end; CPU end to end; collection CPU):", ""]
    for system in (system for system in args.systems if system not in references):
        for other in references:
            pairs = list(zip(results[system], results[other]))
            rounds = ", ".join(f"{o['seconds'] / s['seconds']:.2f} / {o['cpu'] / s['cpu']:.2f} / "
                               f"{o['collect_cpu'] / s['collect_cpu']:.2f}" for s, o in pairs)
            lines.append(f"- {system} vs {other}: {rounds}")
    text = "\n".join([f"Machine: {machine()}.",
                      f"{args.segments} segments of {SEGMENT} steps per measurement, {args.rounds} interleaved rounds "
                      f"(medians)" + (f", {OTHER} from {args.other}" if args.other else "") + ".", ""] + lines)
    print(text)
    if args.output:
        with open(args.output, "w") as file:
            file.write(text + "\n")


if __name__ == "__main__":
    main()
