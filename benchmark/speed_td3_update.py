"""TD3 update phases without the env: tonic_trl's against the same maths with less framework,
in one process, interleaved (A B C A B C ...), so that the host's drifts hit all alike.

    nice -n -5 python -m benchmark.speed_td3_update --threads 2 --rounds 16
    nice -n -5 python -m benchmark.speed_td3_update --threads 1 --rounds 60 --hidden 8 --batch 32

Each system runs Tonic's update phase: 50 batches of 256 drawn from 6,000 stored random
transitions (HalfCheetah's sizes: 17-d observations, 6-d actions), a critic step per batch,
an actor step and a Polyak update every second batch. With `--hidden 8 --batch 32` the
arithmetic almost vanishes and the times are each system's per-batch overhead: Python,
dispatch and autograd.
- tonic_trl: `agents.TD3()._update_phase()` (modules, TorchRL LossModule, lean Adam; it also
  normalizes observations, which the others skip).
- tonic_trl-no-normalizer: the same with the model built without the observation normalizer.
- hand-autograd: `AutogradTD3`, `speed_offpolicy.ManualTD3`'s forward functions on plain
  tensors with gradients by autograd, the fused Adam kernel called directly.
- hand-manual: `ManualTD3` with its hand-written gradients (no autograd at all).
Reported: microseconds per batch (minimum and median over rounds) and each system's speed
relative to tonic_trl's, from the minima and as the median of the ratios paired per round.
"""

import argparse
import statistics
import time

import torch
from tensordict import TensorDict

from benchmark.speed_offpolicy import ManualTD3, td3_model

OBSERVATION_SIZE, ACTION_SIZE, STORED, BATCHES = 17, 6, 6000, 50


def transitions(generator):
    return (torch.randn(STORED, OBSERVATION_SIZE, generator=generator),
            torch.rand(STORED, ACTION_SIZE, generator=generator) * 2 - 1, torch.randn(STORED, generator=generator),
            torch.randn(STORED, OBSERVATION_SIZE, generator=generator), torch.zeros(STORED))


def tonic_trl_phase(data, batch, hidden, normalize=True):
    from torchrl.data import Bounded, Composite, Unbounded

    from tonic_trl import agents, replays

    replay = replays.Buffer(batch_size=batch, steps_before_batches=0, checkpoint=False)
    agent = agents.TD3(model=td3_model(normalize, hidden), replay=replay)
    agent.initialize(Composite(observation=Unbounded(shape=(OBSERVATION_SIZE,))),
                     Bounded(-1, 1, shape=(ACTION_SIZE,)), seed=0)
    observations, actions, rewards, next_observations, terminals = data
    flags = torch.zeros(1, STORED, 1, dtype=torch.bool)
    agent.replay.extend(TensorDict({
        "observation": observations[None], "action": actions[None],
        "next": {"observation": next_observations[None], "reward": rewards[None, :, None], "terminated": flags,
                 "truncated": flags}}, batch_size=[1, STORED]))
    if normalize:
        agent.normalizer.record(observations)
        agent.normalizer.update()
    return agent._update_phase


class AutogradTD3(ManualTD3):
    """ManualTD3's forward functions, with autograd's gradients instead of its own."""

    def __init__(self, observation_size, action_size, hidden=256):
        super().__init__(observation_size, action_size, hidden)
        for tensor in self.actor + self.critic:
            tensor.requires_grad_()

    def critic_gradients(self, observations, actions, rewards, next_observations, terminals):
        y = self.targets(rewards, next_observations, terminals)
        values = self.critic_forward(self.critic, torch.cat([observations, actions], -1))[0][..., 0]
        return torch.autograd.grad((values - y).square().mean(-1).sum(), self.critic)

    def actor_gradients(self, observations):
        critic = [tensor[:1].detach() for tensor in self.critic]  # critic 1
        actions = self.actor_forward(self.actor, observations)[0]
        values = self.critic_forward(critic, torch.cat([observations, actions], -1))[0]
        return torch.autograd.grad(-values.mean(), self.actor)


def hand_phase(data, td3_class, batch, hidden):
    td3 = td3_class(OBSERVATION_SIZE, ACTION_SIZE, hidden)

    def phase():
        indices = torch.randint(STORED, (BATCHES * batch,))
        gathered = [tensor[indices] for tensor in data]
        for index in range(BATCHES):
            td3.update([tensor[index * batch:(index + 1) * batch] for tensor in gathered], actor_step=index % 2 == 1)

    return phase


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--rounds", type=int, default=16)
    parser.add_argument("--hidden", type=int, default=256, help="hidden layer width of every network")
    parser.add_argument("--batch", type=int, default=256)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    data = transitions(torch.Generator().manual_seed(0))
    sizes = dict(batch=args.batch, hidden=args.hidden)
    systems = {"tonic_trl": tonic_trl_phase(data, **sizes),
               "tonic_trl-no-normalizer": tonic_trl_phase(data, normalize=False, **sizes),
               "hand-autograd": hand_phase(data, AutogradTD3, **sizes),
               "hand-manual": hand_phase(data, ManualTD3, **sizes)}
    times = {name: [] for name in systems}
    for phase in systems.values():  # warm-up: allocations and Adam state
        phase(), phase()
    for _ in range(args.rounds):
        for name, phase in systems.items():
            start = time.perf_counter()
            phase()
            times[name].append((time.perf_counter() - start) / BATCHES * 1e6)
    print(f"threads {args.threads}, hidden {args.hidden}, {args.rounds} rounds of one update phase "
          f"({BATCHES} batches of {args.batch}) each\n")
    print("| system | us per batch (min) | (median) | speed vs tonic_trl (min) | (paired per round, median) |")
    print("|---|---|---|---|---|")
    for name, values in times.items():
        paired = statistics.median(base / value for base, value in zip(times["tonic_trl"], values))
        print(f"| {name} | {min(values):.0f} | {statistics.median(values):.0f} | "
              f"{min(times['tonic_trl']) / min(values):.2f} | {paired:.2f} |")


if __name__ == "__main__":
    main()
