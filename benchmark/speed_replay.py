"""The replay's cost inside an off-policy agent: this tonic_trl's `replays.Buffer` next to another
version of it (e.g. an older commit's), in one process, phase by phase.

    git show 520db25:tonic_trl/replays/buffer.py > /tmp/old_buffer.py
    nice -n 10 python benchmark/speed_replay.py --other /tmp/old_buffer.py --algorithm td3 --phases 30

Two agents (TD3 or SAC, HalfCheetah sizes: observations 17, actions 6, MLP(256, 256), batch
256, the speed_offpolicy.py workload) differ only in their Buffer class. Both are filled
with the same 5,000 synthetic steps, then each `update(batch of 50 steps)` (one extend and
one update phase of 50 batches) is timed for the two agents in turn, alternating which goes
first. Interleaving at this grain cancels the drifts of a shared machine's speed, which
separate processes do not. Reports the medians and the per-phase paired ratios (wall-clock
and process CPU time), and whether the two buffers drew the same transitions.
"""

import argparse
import functools
import importlib.util
import statistics
import time

import torch
from tensordict import TensorDict
from torchrl.data import Bounded, Composite, Unbounded

from tonic_trl import agents, explorations, replays
from tonic_trl.agents import td3

WORKERS, STEPS, OBSERVATION, ACTION, WARMUP = 1, 50, 17, 6, 5000


def load_buffer(path):
    spec = importlib.util.spec_from_file_location("other_buffer", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.Buffer


def synthetic_batch(generator):
    shape = (WORKERS, STEPS)
    flags = torch.zeros(*shape, 1, dtype=torch.bool)
    return TensorDict({
        "observation": torch.randn(*shape, OBSERVATION, generator=generator),
        "action": torch.rand(*shape, ACTION, generator=generator) * 2 - 1,
        "next": {"observation": torch.randn(*shape, OBSERVATION, generator=generator),
                 "reward": torch.randn(*shape, 1, generator=generator),
                 "terminated": flags, "truncated": flags, "done": flags}}, batch_size=shape)


def make_agent(algorithm, buffer_class):
    replay = buffer_class(batch_size=256, steps_before_batches=WARMUP, checkpoint=False)
    if algorithm == "td3":
        agent = agents.TD3(model=functools.partial(td3.default_model, sizes=(256, 256)), replay=replay,
                           exploration=explorations.NormalActionNoise(start_steps=WARMUP))
    else:
        agent = agents.SAC(replay=replay, exploration=explorations.NoActionNoise(start_steps=WARMUP))
    agent.initialize(Composite(observation=Unbounded(shape=(OBSERVATION,))), Bounded(-1, 1, shape=(ACTION,)), seed=0)
    return agent


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--other", required=True, help="a buffer.py whose Buffer is the baseline")
    parser.add_argument("--algorithm", choices=("td3", "sac"), default="td3")
    parser.add_argument("--phases", type=int, default=30)
    args = parser.parse_args()
    torch.set_num_threads(1)
    made = {"this": make_agent(args.algorithm, replays.Buffer),
            "other": make_agent(args.algorithm, load_buffer(args.other))}
    generator = torch.Generator().manual_seed(0)
    data = [synthetic_batch(generator) for _ in range(20)]
    steps = 0
    for index in range(WARMUP // STEPS):
        steps += STEPS
        for agent in made.values():
            agent.update(data[index % len(data)], steps)
    times = {name: {"wall": [], "cpu": []} for name in made}
    for index in range(args.phases):
        steps += STEPS
        order = list(made.items())
        for name, agent in (order if index % 2 else order[::-1]):
            wall, cpu = time.perf_counter(), time.process_time()
            agent.update(data[index % len(data)], steps)
            times[name]["wall"].append(time.perf_counter() - wall)
            times[name]["cpu"].append(time.process_time() - cpu)
    print(f"{args.algorithm}, {args.phases} phases (extend + 50 batches of 256), one thread")
    for kind in ("wall", "cpu"):
        ratios = sorted(mine / theirs for mine, theirs in zip(times["this"][kind], times["other"][kind]))
        medians = [statistics.median(times[name][kind]) * 1e3 for name in ("this", "other")]
        print(f"- {kind}: median ms per phase this {medians[0]:.1f}, other {medians[1]:.1f}; per-phase this/other "
              f"median {statistics.median(ratios):.3f} [quartiles {ratios[len(ratios) // 4]:.3f}, "
              f"{ratios[3 * len(ratios) // 4]:.3f}]")
    phases = [made[name].replay.phase() for name in ("this", "other")]
    print("same draws:", all(torch.equal(phases[0].get(key), phases[1].get(key))
                             for key in phases[1].keys(include_nested=True, leaves_only=True)))


if __name__ == "__main__":
    main()
