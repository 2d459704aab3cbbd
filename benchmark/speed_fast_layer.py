"""What each trick of the fast layer's model side buys, in one process: CPU time of an
off-policy update phase (50 batches of 256, HalfCheetah's sizes: 17 observation and 6 action
values, the default networks) and of acting steps (one observation a step, the policy the
collector runs), for the layer on, off, and without one trick at a time.

    nice -n 5 python -m benchmark.speed_fast_layer --rounds 8

The variants run in turns within each round (the order reversed every other round), each on
its own agent built from the same seed, so a loaded host's drifts hit them alike; the agents
learn the same numbers (checked at the end: the layer changes no value). Per-round ratios
are CPU time off (or without) / on: above 1, the trick saves time. An end-to-end gain is a
part's gain weighted by its share of a run (speed_offpolicy.py and speed_ppo.py print the
update and collection times).
"""

import argparse
import statistics
import time

import torch
from tensordict import TensorDict
from torchrl.data import Bounded, Composite, Unbounded
from torchrl.envs.utils import ExplorationType, set_exploration_type

from tonic_trl import agents, explorations, fast, replays
from tonic_trl.fast import update as fast_update
from tonic_trl.trainer import _FiniteActions

OBSERVATION, ACTION, BATCH, ITERATIONS = 17, 6, 256, 50
VARIANTS = {"on": (True, ()), "off": (False, ()), "without-calls": (True, ("calls",)),
            "without-adam": (True, ("adam",))}


def switched(variant):
    """The fast layer as `variant` has it (a context)."""
    flag, tricks = VARIANTS[variant]

    class Both:
        def __enter__(self):
            self.parts = [fast.enabled(flag), fast.without(*tricks)]
            for part in self.parts:
                part.__enter__()

        def __exit__(self, *exc):
            for part in reversed(self.parts):
                part.__exit__(*exc)
    return Both()


def off_policy_agent(algorithm, variant):
    replay = replays.Buffer(size=10 ** 5, batch_size=BATCH, batch_iterations=ITERATIONS, steps_before_batches=0,
                            checkpoint=False)
    make = {"sac": lambda: agents.SAC(replay=replay, exploration=explorations.NoActionNoise(start_steps=0)),
            "td3": lambda: agents.TD3(replay=replay)}[algorithm]
    with switched(variant):
        agent = make()
        agent.initialize(Composite(observation=Unbounded((OBSERVATION,))), Bounded(-1.0, 1.0, (ACTION,)), seed=0)
    generator = torch.Generator().manual_seed(0)
    flags = torch.zeros(1, 5000, 1, dtype=torch.bool)
    agent.replay.extend(TensorDict({
        "observation": torch.randn(1, 5000, OBSERVATION, generator=generator),
        "action": torch.rand(1, 5000, ACTION, generator=generator) * 2 - 1,
        "next": {"observation": torch.randn(1, 5000, OBSERVATION, generator=generator),
                 "reward": torch.randn(1, 5000, 1, generator=generator), "terminated": flags, "truncated": flags}},
        batch_size=[1, 5000]))
    return agent


def phase_seconds(agent, variant):
    """CPU seconds of one update phase, the fast layer as the Trainer opens it."""
    with switched(variant):
        torch.manual_seed(1)  # the losses' own draws (TD3's target noise, SAC's samples)
        start = time.process_time()
        with fast_update.scope(agent):
            agent._update_phase()
        return time.process_time() - start


def acting_policy(algorithm, variant):
    with switched(variant):
        agent = {"ppo": agents.PPO, "sac": lambda: agents.SAC(
            exploration=explorations.NoActionNoise(start_steps=0))}[algorithm]()
        agent.initialize(Composite(observation=Unbounded((OBSERVATION,))), Bounded(-1.0, 1.0, (ACTION,)), seed=0)
    return _FiniteActions(agent.policy, "action")


def acting_seconds(policy, variant, steps=2000):
    """CPU seconds of `steps` acting calls as the collector makes them (one rollout)."""
    observation = TensorDict({"observation": torch.randn(1, OBSERVATION)}, batch_size=[1])
    with switched(variant), set_exploration_type(ExplorationType.RANDOM), torch.inference_mode():
        call = policy.rollout_call()
        start = time.process_time()
        for _ in range(steps):
            call(observation)
        return time.process_time() - start


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=8)
    parser.add_argument("--parts", default="update-sac,update-td3,acting-ppo,acting-sac")
    args = parser.parse_args()
    torch.set_num_threads(1)
    parts = args.parts.split(",")
    subjects = {}
    for part in parts:
        kind, algorithm = part.split("-")
        subjects[part] = {variant: (off_policy_agent if kind == "update" else acting_policy)(algorithm, variant)
                          for variant in VARIANTS}
    seconds = {part: {variant: [] for variant in VARIANTS} for part in parts}
    for round_index in range(args.rounds):
        for part in parts:
            measure = phase_seconds if part.startswith("update") else acting_seconds
            order = list(VARIANTS) if round_index % 2 == 0 else list(VARIANTS)[::-1]
            for variant in order:
                seconds[part][variant].append(measure(subjects[part][variant], variant))
        print(f"round {round_index + 1}: " + "; ".join(
            f"{part} " + " ".join(f"{variant} {seconds[part][variant][-1]:.3f}" for variant in VARIANTS)
            for part in parts), flush=True)
    for part in parts:  # the layer changes no value: every variant's agent learned the same
        if part.startswith("update"):
            states = [subjects[part][variant].model.state_dict() for variant in VARIANTS]
            assert all(torch.equal(value, state[key]) for state in states[1:] for key, value in states[0].items()
                       if isinstance(value, torch.Tensor)), part
    print(f"\nCPU seconds per {ITERATIONS}-batch update phase or 2000 acting steps, {args.rounds} rounds; "
          "ratios to the layer on, per round (median):")
    for part in parts:
        on = seconds[part]["on"]
        print(f"- {part}: on {statistics.median(on):.3f} s")
        for variant in list(VARIANTS)[1:]:
            ratios = [other / mine for other, mine in zip(seconds[part][variant], on)]
            print(f"  - {variant} / on: {statistics.median(ratios):.3f} "
                  f"[{', '.join(f'{ratio:.3f}' for ratio in ratios)}]")


if __name__ == "__main__":
    main()
