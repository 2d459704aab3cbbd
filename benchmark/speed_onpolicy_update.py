"""CPU time of one on-policy update (a whole segment's actor and critic iterations) on a
fixed synthetic 4096-step segment with HalfCheetah's sizes (17-d observations, 6-d
actions), one thread, Tonic's default agents. CPU time, not wall-clock: it holds up on a
shared machine. Prints JSON: agent -> median CPU seconds per update (the first, warm-up,
left out), and each agent's actor iterations in the last update.

    python -m benchmark.speed_onpolicy_update PPO-80 A2C TRPO    # PPO-80: kl_threshold=inf
    python -m benchmark.speed_onpolicy_update PPO PPO-device     # PPO(stop_on_device=True)

Comparing two versions: run it with PYTHONPATH set to each, alternately, in fresh
processes; it also runs the versions before the one-loss API (`actor_loss=`).
"""

import inspect
import json
import statistics
import sys
import time

import torch
from tensordict import TensorDict
from torchrl.data import Bounded, Composite, Unbounded

from tonic_trl import agents, losses

OBSERVATION, ACTION, STEPS = 17, 6, 4096


def make(name):
    if name == "PPO-80":
        if "loss" in inspect.signature(agents.PPO.__init__).parameters:
            return agents.PPO(loss=lambda actor, critic: losses.ClippedRatioLoss(actor, critic, kl_threshold=float("inf")))
        return agents.PPO(actor_loss=lambda actor: losses.ClippedRatioLoss(actor, kl_threshold=float("inf")))
    if name == "PPO-device":
        return agents.PPO(stop_on_device=True)
    return getattr(agents, name)()


def segment(seed):
    generator = torch.Generator().manual_seed(seed)
    flags = torch.zeros(1, STEPS, 1, dtype=torch.bool)
    return TensorDict({"observation": torch.randn(1, STEPS, OBSERVATION, generator=generator),
                       "action": torch.rand(1, STEPS, ACTION, generator=generator) * 2 - 1,
                       "next": {"observation": torch.randn(1, STEPS, OBSERVATION, generator=generator),
                                "reward": torch.randn(1, STEPS, 1, generator=generator), "terminated": flags,
                                "truncated": flags, "done": flags}}, batch_size=[1, STEPS])


def main():
    torch.set_num_threads(1)
    result = {}
    for name in sys.argv[1:]:
        agent = make(name)
        agent.initialize(Composite(observation=Unbounded((OBSERVATION,))), Bounded(-1, 1, shape=(ACTION,)), seed=0)
        times = []
        for index in range(4):
            batch = segment(index)
            start = time.process_time()
            metrics = agent.update(batch, STEPS * (index + 1))
            times.append(time.process_time() - start)
        result[name] = statistics.median(times[1:])
        result[f"{name} actor iterations"] = int(metrics.get("actor/iterations", 1))
    print(json.dumps(result))


if __name__ == "__main__":
    main()
