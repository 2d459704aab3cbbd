"""CPU time of one off-policy batch update (critic step, actor step, targets) of the
tonic_trl on the path, at batch 256 with the default 256x256 networks, 17-d observations
and 6-d actions (HalfCheetah's), one thread. CPU time, not wall-clock: it holds up on a
shared machine.

    python -m benchmark.speed_update --algorithm td3            # median ms per batch
    python -m benchmark.speed_update --algorithm td3 --adam     # optimizers.Adam vs torch's
                                                                # Adam(fused=True), interleaved

Comparing two versions: run it with PYTHONPATH set to each, alternately, in fresh processes.
"""

import argparse
import statistics
import time

import torch
from tensordict import TensorDict
from torchrl.data import Bounded, Composite, Unbounded

from tonic_trl import agents, replays

OBSERVATION, ACTION, STORED, BATCHES = 17, 6, 6000, 50


def agent_with_data(algorithm):
    generator = torch.Generator().manual_seed(0)
    replay = replays.Buffer(batch_size=256, steps_before_batches=0, checkpoint=False)
    agent = agents.TD3(replay=replay) if algorithm == "td3" else agents.SAC(replay=replay)
    agent.initialize(Composite(observation=Unbounded(shape=(OBSERVATION,))), Bounded(-1, 1, shape=(ACTION,)), seed=0)
    flags = torch.zeros(1, STORED, 1, dtype=torch.bool)
    observations = torch.randn(1, STORED, OBSERVATION, generator=generator)
    agent.replay.extend(TensorDict({
        "observation": observations, "action": torch.rand(1, STORED, ACTION, generator=generator) * 2 - 1,
        "next": {"observation": torch.randn(1, STORED, OBSERVATION, generator=generator),
                 "reward": torch.randn(1, STORED, 1, generator=generator), "terminated": flags, "truncated": flags}},
        batch_size=[1, STORED]))
    agent.normalizer.record(observations.reshape(-1, OBSERVATION))
    agent.normalizer.update()
    return agent


def ms_per_batch(agent):
    start = time.process_time()
    agent._update_phase()
    return (time.process_time() - start) / BATCHES * 1e3


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--algorithm", choices=["td3", "sac"], default="td3")
    parser.add_argument("--rounds", type=int, default=8)
    parser.add_argument("--adam", action="store_true")
    args = parser.parse_args()
    torch.set_num_threads(1)
    agent = agent_with_data(args.algorithm)
    agent._update_phase()  # warm-up (optimizer state, allocations)
    if not args.adam:
        print(f"{statistics.median(ms_per_batch(agent) for _ in range(args.rounds)):.2f}")
        return
    lean = (agent.actor_optimizer, agent.critic_optimizer)
    fused = tuple(torch.optim.Adam(optimizer.param_groups[0]["params"], lr=optimizer.param_groups[0]["lr"], fused=True)
                  for optimizer in lean)
    times = {"lean": [], "fused": []}
    for index in range(args.rounds + 1):
        for name, optimizers in ((("lean", lean), ("fused", fused)) if index % 2 else (("fused", fused), ("lean", lean))):
            agent.actor_optimizer, agent.critic_optimizer = optimizers
            value = ms_per_batch(agent)
            if index:  # the first round warms up the fused optimizers
                times[name].append(value)
    ratios = [lean / fused for lean, fused in zip(times["lean"], times["fused"])]
    print(f"ms per batch: optimizers.Adam {statistics.median(times['lean']):.2f}, torch fused "
          f"{statistics.median(times['fused']):.2f}; per-round ratios {', '.join(f'{r:.3f}' for r in ratios)}; "
          f"median {statistics.median(ratios):.3f}")


if __name__ == "__main__":
    main()
