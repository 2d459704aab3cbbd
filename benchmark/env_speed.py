"""Env steps per second on HalfCheetah-v5 with random actions, as ratios to raw gymnasium.

    python benchmark/env_speed.py [--steps 4000] [--rounds 5] [--systems 1,2] [--layer-off]
                                  [--collect] [--other PATH] [--clock cpu] [--grad-mode inference]

Each measurement runs in a fresh process, which steps raw gymnasium and then the system, the
same number of steps: its ratio is the system's rate over that raw rate, so that machine
noise hits both alike. The systems alternate round after round (A B C A B C ...), and the
table gives the median of the per-round ratios, and each round's. Systems:
1. tonic_trl `Gym("HalfCheetah-v5")`, 1 worker, with its transforms;
2. tonic_trl `distribute(lambda: Gym("HalfCheetah-v5"), sequential=8)`;
3. TorchRL's `GymEnv` with its equivalent transforms (DoubleToFloat, StepCounter, ActionScaling,
   ClipTransform);
4. tonic_trl's `wrap(GymEnv("HalfCheetah-v5"))`.
Systems 1-4 step with `step_and_maybe_reset`, the loop a collector runs, on precomputed actions.
- `--layer-off`: 1 and 2 again with the fast layer off (`TONIC_TRL_FAST=0`), which gives what
  the layer's env step buys.
- `--collect`: the trainer's collector (`fast.lean(Collector)`, PPO's policy) over system 1,
  frames of 1,000 steps, with the layer on, and with the layer on but TorchRL's own `Collector`
  (`TONIC_TRL_FAST_WITHOUT=collector`): what the lean collector buys.
- `--other PATH`: systems 1 and 2 (and the collector with `--collect`) run from another
  tonic_trl checkout (e.g. the code before a change), for paired before/after ratios.
`--clock cpu` times the process's CPU time instead of the wall clock (steadier on a shared
host); `--grad-mode` runs systems 1-4 under "grad" (the default), "no_grad" or "inference".
"""

import argparse
import contextlib
import json
import os
import statistics
import subprocess
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
GRAD_MODES = ("grad", "no_grad", "inference")
CLOCKS = {"wall": time.perf_counter, "cpu": time.process_time}


def raw_gymnasium(steps, actions, clock):
    import gymnasium
    env = gymnasium.make("HalfCheetah-v5")
    env.reset(seed=0)
    start = clock()
    for index in range(steps):
        _, _, terminated, truncated, _ = env.step(actions[index])
        if terminated or truncated:
            env.reset()
    return steps / (clock() - start)


def torchrl_loop(env, steps, actions, clock, grad_mode):
    """The loop a collector runs: step_and_maybe_reset with a precomputed action."""
    import torch
    modes = {"grad": contextlib.nullcontext, "no_grad": torch.no_grad, "inference": torch.inference_mode}
    workers = env.batch_size.numel()
    # Split beforehand, as the raw loop indexes a numpy array: the harness should cost nothing.
    actions = list(torch.from_numpy(actions).reshape(-1, *env.action_spec.shape).unbind(0))
    tensordict = env.reset()
    start = clock()
    with modes[grad_mode]():
        for index in range(steps // workers):
            tensordict.set("action", actions[index])
            _, tensordict = env.step_and_maybe_reset(tensordict)
    return steps // workers * workers / (clock() - start)


def collect(steps, clock, frames=1000):
    """Env steps/s of the trainer's collector with PPO's policy over Gym("HalfCheetah-v5")."""
    import tonic_trl
    from tonic_trl.envs import Gym
    from tonic_trl.trainer import _FiniteActions
    from torchrl.collectors import Collector
    from torchrl.envs.utils import ExplorationType
    try:
        from tonic_trl import fast
        collector_class = fast.lean(Collector)
    except (ImportError, AttributeError):  # a checkout from before the fast layer's collector
        from tonic_trl.collectors import LeanCollector as collector_class
    env = Gym("HalfCheetah-v5")
    env.set_seed(0)
    agent = tonic_trl.agents.PPO()
    agent.initialize(env.observation_spec, env.action_spec, seed=0)
    collector = collector_class(env, _FiniteActions(agent.policy, "action"), frames_per_batch=frames,
                                total_frames=-1, exploration_type=ExplorationType.RANDOM, track_traj_ids=False,
                                auto_register_policy_transforms=False)
    batches = iter(collector)
    next(batches)  # warm-up
    count = max(steps // frames, 1)
    start = clock()
    for _ in range(count):
        next(batches)
    rate = count * frames / (clock() - start)
    collector.shutdown()
    return rate


def build(system):
    from tonic_trl.envs import Gym, distribute, wrap
    from torchrl.envs import ActionScaling, ClipTransform, Compose, DoubleToFloat, GymEnv, StepCounter
    from torchrl.envs import TransformedEnv
    if system == "gym":
        return Gym("HalfCheetah-v5")
    if system == "sequential":
        return distribute(lambda: Gym("HalfCheetah-v5"), sequential=8)
    if system == "torchrl":
        return TransformedEnv(GymEnv("HalfCheetah-v5"), Compose(
            DoubleToFloat(), StepCounter(1000), ActionScaling(), ClipTransform(in_keys_inv=["action"], low=-1.0,
                                                                               high=1.0)))
    return wrap(GymEnv("HalfCheetah-v5"))


def child(system, steps, clock_name, grad_mode):
    """One measurement in this process: raw gymnasium, then the system."""
    import numpy as np
    import torch
    torch.set_num_threads(1)
    clock = CLOCKS[clock_name]
    actions = np.random.default_rng(0).uniform(-1, 1, (steps, 6)).astype(np.float32)
    if system == "collect":
        collect(200, clock)  # (imports and first calls out of the timing)
        raw = raw_gymnasium(steps, actions, clock)
        rate = collect(steps, clock)
    else:
        env = build(system)
        raw = raw_gymnasium(steps, actions, clock)
        rate = torchrl_loop(env, steps, actions, clock, grad_mode)
        env.close()
    print(json.dumps({"raw": raw, "rate": rate}))


# name: (child system, fast-layer environment, checkout)
SYSTEMS = {
    "tonic_trl Gym, 1 worker": ("gym", {}, None),
    "tonic_trl distribute(sequential=8)": ("sequential", {}, None),
    "torchrl GymEnv + transforms": ("torchrl", {}, None),
    "tonic_trl wrap(GymEnv)": ("wrap", {}, None),
}
LAYER_OFF = {
    "tonic_trl Gym, 1 worker, layer off": ("gym", {"TONIC_TRL_FAST": "0"}, None),
    "tonic_trl distribute(sequential=8), layer off": ("sequential", {"TONIC_TRL_FAST": "0"}, None),
}
COLLECT = {
    "collector, PPO policy, Gym 1 worker": ("collect", {}, None),
    "collector, PPO policy, TorchRL's Collector": ("collect", {"TONIC_TRL_FAST_WITHOUT": "collector"}, None),
}


def measure(system, environment, checkout, arguments):
    env = {**os.environ, **environment, "OMP_NUM_THREADS": "1"}
    env["PYTHONPATH"] = os.pathsep.join([checkout or ROOT, *filter(None, [os.environ.get("PYTHONPATH")])])
    command = [sys.executable, os.path.abspath(__file__), "--child", system, "--steps", str(arguments.steps),
               "--clock", arguments.clock, "--grad-mode", arguments.grad_mode]
    output = subprocess.run(command, env=env, capture_output=True, text=True, cwd=checkout or ROOT)
    if output.returncode:
        raise RuntimeError(f"{system} failed:\n{output.stderr[-3000:]}")
    return json.loads(output.stdout.strip().splitlines()[-1])


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=4000)
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--systems", help="comma-separated numbers of systems 1-4 to run (default: all)")
    parser.add_argument("--layer-off", action="store_true", help="also systems 1 and 2 with the fast layer off")
    parser.add_argument("--collect", action="store_true", help="also the trainer's collector, lean and TorchRL's")
    parser.add_argument("--other", help="a tonic_trl checkout whose systems 1 and 2 (and collector) run too")
    parser.add_argument("--grad-mode", choices=GRAD_MODES, default="grad")
    parser.add_argument("--clock", choices=list(CLOCKS), default="wall")
    parser.add_argument("--child", help=argparse.SUPPRESS)
    arguments = parser.parse_args()
    if arguments.child:
        return child(arguments.child, arguments.steps, arguments.clock, arguments.grad_mode)
    chosen = [int(number) - 1 for number in arguments.systems.split(",")] if arguments.systems else range(4)
    systems = {name: spec for index, (name, spec) in enumerate(SYSTEMS.items()) if index in chosen}
    if arguments.layer_off:
        systems.update({name: spec for name, spec in LAYER_OFF.items() if spec[0] in {s for s, _, _ in systems.values()}})
    if arguments.collect:
        systems.update(COLLECT)
    if arguments.other:
        other = os.path.abspath(arguments.other)
        for name, (system, environment, _) in list(systems.items()):
            if system in ("gym", "sequential", "collect") and not environment:
                systems[f"{name}, other"] = (system, environment, other)
    results = {name: [] for name in systems}
    loads = []
    for _ in range(arguments.rounds):
        loads.append(os.getloadavg()[0])
        for name, spec in systems.items():
            results[name].append(measure(*spec, arguments))
            print(f"{name}: {results[name][-1]['rate'] / results[name][-1]['raw']:.2f}", file=sys.stderr, flush=True)
    per = " per CPU s" if arguments.clock == "cpu" else ""
    print(f"{arguments.rounds} rounds of {arguments.steps} steps, clock {arguments.clock}, grad mode "
          f"{arguments.grad_mode}; 1-minute load average at each round's start: "
          + " ".join(f"{load:.1f}" for load in loads) + (f"; other: {arguments.other}" if arguments.other else ""))
    print()
    print(f"| system | steps{per} (median) | raw gymnasium (median) | ratio to raw gymnasium (median) | per-round ratios |")
    print("|---|---|---|---|---|")
    for name, values in results.items():
        ratios = [value["rate"] / value["raw"] for value in values]
        rounds = " ".join(f"{ratio:.2f}" for ratio in ratios)
        print(f"| {name} | {statistics.median(v['rate'] for v in values):,.0f} | "
              f"{statistics.median(v['raw'] for v in values):,.0f} | {statistics.median(ratios):.2f} | {rounds} |")


if __name__ == "__main__":
    main()
