"""Env steps per second on HalfCheetah-v5 with random actions, as ratios to raw gymnasium.

    python benchmark/env_speed.py [--steps 5000] [--rounds 5] [--grad-mode inference] [--clock cpu] [--systems 1,2]

Systems run interleaved (A B C D A B C D ...) in one process, and each ratio is
the median over rounds, so that machine noise hits every system alike. The TorchRL-side
loops run under `--grad-mode`: "grad" (the default, as the earlier tables in
benchmark/results/env_speed.md), "no_grad", as TorchRL's Collector steps its env, or
"inference", as tonic_trl's trainer (`collectors.LeanCollector`) does. `--clock cpu` times
the process's CPU time instead of the wall clock (steadier on a shared host).
"""

import argparse
import contextlib
import statistics
import time

import gymnasium
import numpy as np
import torch


GRAD_MODES = {"grad": contextlib.nullcontext, "no_grad": torch.no_grad, "inference": torch.inference_mode}
GRAD_MODE = ["grad"]
CLOCKS = {"wall": time.perf_counter, "cpu": time.process_time}
CLOCK = [time.perf_counter]


def raw_gymnasium(steps, actions):
    env = gymnasium.make("HalfCheetah-v5")
    env.reset(seed=0)
    start = CLOCK[0]()
    for index in range(steps):
        _, _, terminated, truncated, _ = env.step(actions[index])
        if terminated or truncated:
            env.reset()
    return steps / (CLOCK[0]() - start)


def torchrl_loop(env, steps, actions):
    """The loop a collector runs: step_and_maybe_reset with a precomputed action."""
    workers = env.batch_size.numel()
    # Split beforehand, as the raw loop indexes a numpy array: the harness should cost nothing.
    actions = list(torch.from_numpy(actions).reshape(-1, *env.action_spec.shape).unbind(0))
    tensordict = env.reset()
    start = CLOCK[0]()
    with GRAD_MODES[GRAD_MODE[0]]():
        for index in range(steps // workers):
            tensordict.set("action", actions[index])
            _, tensordict = env.step_and_maybe_reset(tensordict)
    return steps // workers * workers / (CLOCK[0]() - start)


def tonic_trl_env():
    from tonic_trl.envs import Gym
    return Gym("HalfCheetah-v5")


def tonic_trl_sequential():
    from tonic_trl.envs import Gym, distribute
    return distribute(lambda: Gym("HalfCheetah-v5"), sequential=8)


def torchrl_gymenv():
    """TorchRL's own route to the same behaviour: GymEnv + float + rescale + clip + step counter."""
    from torchrl.envs import ActionScaling, ClipTransform, Compose, DoubleToFloat, GymEnv, StepCounter
    from torchrl.envs import TransformedEnv
    env = GymEnv("HalfCheetah-v5")
    return TransformedEnv(env, Compose(DoubleToFloat(), StepCounter(1000), ActionScaling(),
                                       ClipTransform(in_keys_inv=["action"], low=-1.0, high=1.0)))


def wrapped_gymenv():
    """Our transforms on TorchRL's GymEnv."""
    from torchrl.envs import GymEnv

    from tonic_trl.envs import wrap
    return wrap(GymEnv("HalfCheetah-v5"))


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=5000)
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--grad-mode", choices=list(GRAD_MODES), default="grad")
    parser.add_argument("--clock", choices=list(CLOCKS), default="wall")
    parser.add_argument("--systems", help="comma-separated numbers of the systems to run (1-4, in the "
                        "order of the table; default: all)")
    arguments = parser.parse_args()
    GRAD_MODE[0], CLOCK[0] = arguments.grad_mode, CLOCKS[arguments.clock]
    torch.set_num_threads(1)
    actions = np.random.default_rng(0).uniform(-1, 1, (arguments.steps, 6)).astype(np.float32)
    builders = {
        "tonic_trl Gym, 1 worker": tonic_trl_env,
        "tonic_trl distribute(sequential=8)": tonic_trl_sequential,
        "torchrl GymEnv + transforms": torchrl_gymenv,
        "tonic_trl wrap(GymEnv)": wrapped_gymenv,
    }
    if arguments.systems:
        chosen = [int(number) - 1 for number in arguments.systems.split(",")]
        builders = {name: build for index, (name, build) in enumerate(builders.items()) if index in chosen}
    envs = {name: build() for name, build in builders.items()}
    rates = {name: [] for name in ["raw gymnasium", *builders]}
    for _ in range(arguments.rounds):
        rates["raw gymnasium"].append(raw_gymnasium(arguments.steps, actions))
        for name, env in envs.items():
            rates[name].append(torchrl_loop(env, arguments.steps, actions))
    baseline = rates["raw gymnasium"]
    per = " per CPU s" if arguments.clock == "cpu" else ""
    print(f"| system | steps{per} (median) | ratio to raw gymnasium (median of per-round ratios) | per-round ratios |")
    print("|---|---|---|---|")
    for name, values in rates.items():
        ratios = [value / base for value, base in zip(values, baseline)]
        rounds = " ".join(f"{ratio:.2f}" for ratio in ratios)
        print(f"| {name} | {statistics.median(values):,.0f} | {statistics.median(ratios):.2f} | {rounds} |")


if __name__ == "__main__":
    main()
