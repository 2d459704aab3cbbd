"""CPU cost of the on-policy agents' device-side decisions against Tonic's host reads: PPO's
KL stop and zero-advantage skip (`PPO(stop_on_device=True, skip_on_device=True)`), A2C's skip
(`A2C(skip_on_device=True)`) and TRPO's line search (`ConjugateGradient(on_device=True)`),
the paths an agent on CUDA takes by default.

    nice -n 10 python -m benchmark.speed_device_paths --rounds 12
    python -m benchmark.speed_device_paths --device cuda --rounds 8    # (speed_gpu.py runs it too)

Each algorithm's host-read agent and device-path agent are built from the same seed and
updated on the same synthetic 4096-step segments (HalfCheetah's sizes: 17-d observations,
6-d actions), one thread; they learn the same (the script checks that their
metrics are equal at every round), so each round gives both the same work. The order
alternates per round (host first, then device first). Reported: CPU time per update
(time.process_time, which holds up on a shared host) of each, median over the rounds after
the first (a warm-up), and the per-round ratio device / host (above 1: the device path costs
more), with PPO's actor iterations and TRPO's backtracking steps. With `--device cuda` the
agents and segments are on the GPU and the time is wall-clock, synchronized before and after
each update; the metrics are then compared within float tolerance (the paths launch other
kernels, which need not round alike), their largest difference shown.
"""

import argparse
import statistics
import time

import torch
from tensordict import TensorDict
from torchrl.data import Bounded, Composite, Unbounded

from tonic_trl import agents, losses

OBSERVATION, ACTION, STEPS = 17, 6, 4096

SYSTEMS = {
    "PPO": (lambda: agents.PPO(stop_on_device=False, skip_on_device=False),
            lambda: agents.PPO(stop_on_device=True, skip_on_device=True)),
    "A2C": (lambda: agents.A2C(skip_on_device=False), lambda: agents.A2C(skip_on_device=True)),
    "TRPO": (lambda: agents.TRPO(actor_optimizer=lambda p: losses.ConjugateGradient(p, on_device=False)),
             lambda: agents.TRPO(actor_optimizer=lambda p: losses.ConjugateGradient(p, on_device=True))),
}


def segment(seed):
    """A synthetic segment of STEPS steps with no episode end, the same for a given seed."""
    generator = torch.Generator().manual_seed(seed)
    flags = torch.zeros(1, STEPS, 1, dtype=torch.bool)
    return TensorDict({"observation": torch.randn(1, STEPS, OBSERVATION, generator=generator),
                       "action": torch.rand(1, STEPS, ACTION, generator=generator) * 2 - 1,
                       "next": {"observation": torch.randn(1, STEPS, OBSERVATION, generator=generator),
                                "reward": torch.randn(1, STEPS, 1, generator=generator), "terminated": flags,
                                "truncated": flags, "done": flags}}, batch_size=[1, STEPS])


def timed_update(agent, index, device):
    batch = segment(index).to(device)
    cuda = device.type == "cuda"
    clock = time.perf_counter if cuda else time.process_time
    if cuda:
        torch.cuda.synchronize(device)
    start = clock()
    metrics = agent.update(batch, STEPS * (index + 1))
    if cuda:
        torch.cuda.synchronize(device)
    return clock() - start, metrics


def difference(a, b):
    """The largest absolute difference between two updates' metrics (inf: other keys or shapes)."""
    if a.keys() != b.keys():
        return float("inf")
    largest = 0.0
    for key in a:
        x, y = torch.as_tensor(a[key]).double().cpu(), torch.as_tensor(b[key]).double().cpu()
        if x.shape != y.shape:
            return float("inf")
        if not torch.equal(x, y):
            largest = max(largest, float((x - y).abs().max()))
    return largest


def measure(name, rounds, device):
    pair = []
    for make in SYSTEMS[name]:
        agent = make()
        agent.device = device
        agent.initialize(Composite(observation=Unbounded((OBSERVATION,))), Bounded(-1, 1, shape=(ACTION,)), seed=0)
        pair.append(agent)
    times, details, differences = [], [], []
    for index in range(rounds):
        order = (0, 1) if index % 2 == 0 else (1, 0)
        results = {}
        for which in order:
            results[which] = timed_update(pair[which], index, device)
        (host_time, host_metrics), (device_time, device_metrics) = results[0], results[1]
        differences.append(difference(host_metrics, device_metrics))
        if differences[-1] > (0 if device.type == "cpu" else 1e-3):
            raise SystemExit(f"{name}: the device path's metrics differ from the host reads' at round {index} "
                             f"(largest difference {differences[-1]:.3g})")
        times.append((host_time, device_time))
        details.append(int(host_metrics.get("actor/iterations", 0)) if name == "PPO" else
                       int(host_metrics["actor/backtrack_steps"].reshape(-1)[0]) if name == "TRPO" else None)
    kept = times[1:]
    ratios = [device / host for host, device in kept]
    return {"host": statistics.median(host for host, _ in kept),
            "device": statistics.median(device for _, device in kept),
            "ratios": ratios, "median": statistics.median(ratios), "details": details[1:],
            "difference": max(differences)}


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rounds", type=int, default=12)
    parser.add_argument("--systems", default="PPO,A2C,TRPO")
    parser.add_argument("--device", default="cpu", help="cpu (default), cuda, cuda:N or auto")
    args = parser.parse_args(argv)
    from tonic_trl import devices
    device = devices.resolve(args.device)
    torch.set_num_threads(1)
    clock = "CPU time" if device.type == "cpu" else "wall-clock time (synchronized)"
    print(f"{device}, torch {torch.__version__}, 1 thread, {args.rounds} rounds (the first a warm-up), "
          f"{clock} per update")
    print("| agent | host reads (s) | device path (s) | device / host, median | per round | metrics' largest "
          "difference | detail |")
    print("|---|---|---|---|---|---|---|")
    for name in args.systems.split(","):
        result = measure(name, args.rounds, device)
        detail = {"PPO": "actor iterations ", "TRPO": "backtracking steps "}.get(name, "")
        detail += ", ".join(str(value) for value in result["details"]) if detail else "-"
        print(f"| {name} | {result['host']:.3f} | {result['device']:.3f} | {result['median']:.2f} | "
              f"{', '.join(f'{ratio:.2f}' for ratio in result['ratios'])} | {result['difference']:.3g} | "
              f"{detail} |", flush=True)


if __name__ == "__main__":
    main()
