"""Speed on one device (a GPU, or the CPU): SAC and TD3 on HalfCheetah-v5 with the matched
workload of speed_offpolicy.py and PPO with speed_ppo.py's, each as tonic_trl eager, tonic_trl
compiled, Stable-Baselines3 and a hand-written pure-torch loop, all on that device, in one run.

    python -m benchmark.speed_gpu --device cuda --end 6500 --segments 2 --budget 450 --output speed_gpu_run.md
    nice -n 10 python -m benchmark.speed_gpu --device cpu --threads 1 --end 6000 --segments 2

Workloads (the functions of speed_offpolicy.py and speed_ppo.py, given the device):
- sac, td3: MLP(256, 256) actor and twin critics, batch 256, one critic update per env step,
  5,000 uniform warm-up steps; env steps/s over the window 5,500 -> `--end` (7,000 in
  speed_offpolicy.py), so the first update's compilation (at step 5,000) falls outside it.
- ppo: Tonic's PPO (4096-step segments, 80 full-batch iterations, KL stop at 0.015);
  env steps/s after the first segment ("steady": its compilation and warm-up left out) and
  over the whole run.
Systems: tonic_trl (`agents.X(device=...)`, eager), tonic_trl-compiled (`compile=True`;
`--compile reduce-overhead` adds CUDA graphs on CUDA), for PPO only tonic_trl-host-reads
(`PPO(stop_on_device=False, skip_on_device=False)`: Tonic's KL stop and zero-advantage skip
read on the host, the CPU's default; on CUDA plain tonic_trl decides both on the device), sb3
(`device=`), hand (the CleanRL-style loops of those scripts run with the device as the default device: networks,
replay and indices on it, the observation crossing each step). The envs run on the CPU in
every system. Each measurement is a fresh process; per round the eager systems of every
algorithm run first, then the compiled ones (the slowest to start); the ratios come from
the same run. A system that fails is reported with its error line and the others go on;
past `--budget` seconds the remaining measurements are skipped (so a GPU lease is not
overrun). LeanRL's reference: SAC at 725 env steps/s compiled with CUDA graphs on an H100
(CleanRL's eager SAC: about 145). First, unless `--paths-rounds 0`, `speed_device_paths.py`
times the on-policy agents' device-side decisions (PPO's stop and skip, A2C's skip, TRPO's
line search) against their host reads, update by update on the same device (at most 150 s,
counted in the budget); its table is printed after the main one.
"""

import argparse
import json
import os
import statistics
import subprocess
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SYSTEMS = ("tonic_trl", "sb3", "hand", "tonic_trl-compiled", "tonic_trl-host-reads")
PPO_ONLY = ("tonic_trl-host-reads",)  # PPO with the KL stop and skip read on the host (the CPU default)
LEANRL_SAC = 725.0  # env steps/s, LeanRL's compiled SAC with CUDA graphs on an H100


def child(algorithm, system, device, compile_mode, end, segments):
    """One measurement in this process: {"rate": env steps/s, ...}."""
    compile_option = True if compile_mode == "default" else compile_mode
    if algorithm in ("sac", "td3"):
        from benchmark import speed_offpolicy as off
        off.END = end  # the window's end (and the run's length)
        if system == "tonic_trl":
            rates = off.tonic_trl_system(algorithm, device=device)
        elif system == "tonic_trl-compiled":
            rates = off.tonic_trl_system(algorithm, device=device, compile=compile_option)
        elif system == "sb3":
            rates = off.sb3_system(algorithm, device=device)
        else:
            rates = off.hand_system(off.td3_learner if algorithm == "td3" else off.sac_learner, device=device)
        return {"rate": rates["wall"], "cpu_rate": rates["cpu"]}
    from benchmark import speed_ppo as ppo
    if system == "tonic_trl":
        result = ppo.measure_tonic_trl(segments, 0, device=device)
    elif system == "tonic_trl-host-reads":
        result = ppo.measure_tonic_trl(segments, 0, device=device, on_device=False)
    elif system == "tonic_trl-compiled":
        result = ppo.measure_tonic_trl(segments, 0, device=device, compile=compile_option)
    elif system == "sb3":
        result = ppo.measure_sb3(segments, 0, device=device)
    else:
        result = ppo.measure_pure_torch(segments, 0, device=device)
    return {"rate": ppo.steady(result), "whole_run_rate": result["steps"] / result["seconds"],
            "actor_iterations": result["actor_iterations"]}


def measure(algorithm, system, args):
    environment = dict(os.environ, OMP_NUM_THREADS=str(args.threads), MKL_NUM_THREADS=str(args.threads))
    command = [sys.executable, "-m", "benchmark.speed_gpu", "--child", algorithm, system, "--device", args.device,
               "--compile", args.compile, "--end", str(args.end), "--segments", str(args.segments),
               "--threads", str(args.threads)]
    start = time.perf_counter()
    try:
        output = subprocess.run(command, cwd=ROOT, env=environment, capture_output=True, text=True,
                                timeout=args.timeout)
    except subprocess.TimeoutExpired:
        return {"error": f"timed out after {args.timeout} s"}
    if output.returncode != 0:
        lines = [line for line in output.stderr.strip().splitlines() if line.strip()]
        return {"error": lines[-1] if lines else f"exit code {output.returncode}"}
    result = json.loads(output.stdout.strip().splitlines()[-1])
    result["process_seconds"] = time.perf_counter() - start
    return result


def device_paths(args):
    """speed_device_paths.py's table on this device (host reads against device-side decisions)."""
    command = [sys.executable, "-m", "benchmark.speed_device_paths", "--device", args.device,
               "--rounds", str(args.paths_rounds)]
    timeout = min(args.timeout, 150)
    try:
        output = subprocess.run(command, cwd=ROOT, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return f"Device paths: timed out after {timeout:.0f} s"
    lines = [line for line in output.stdout.splitlines() if line.strip() and "[torchrl]" not in line]
    if output.returncode != 0:
        errors = [line for line in output.stderr.strip().splitlines() if line.strip()]
        lines.append(f"Device paths failed: {errors[-1] if errors else output.returncode}")
    return "Device paths (speed_device_paths.py):\n\n" + "\n".join(lines)


def device_name(device):
    import torch
    if torch.device(device).type == "cuda":
        name = torch.cuda.get_device_name(torch.device(device))
        return f"{name} (torch {torch.__version__}, CUDA {torch.version.cuda})"
    model = next((line.split(":", 1)[1].strip() for line in open("/proc/cpuinfo") if line.startswith("model name")),
                 "CPU") if os.path.exists("/proc/cpuinfo") else "CPU"
    return f"{model}, {os.cpu_count()} cores (torch {torch.__version__})"


def table(results, algorithms):
    """The medians and their ratios; SAC's also against LeanRL's published H100 number."""
    lines = ["| algorithm | system | env steps/s (median) | vs sb3 | vs hand | vs tonic_trl eager | rounds |",
             "|---|---|---|---|---|---|---|"]
    for algorithm in algorithms:
        medians = {}
        for system, rounds in results[algorithm].items():
            rates = [result["rate"] for result in rounds if "rate" in result]
            medians[system] = statistics.median(rates) if rates else None
        for system, rounds in results[algorithm].items():
            rate = medians[system]
            cells = [f"{rate:.1f}" if rate else "failed"]
            for other in ("sb3", "hand", "tonic_trl"):
                cells.append(f"{rate / medians[other]:.2f}" if rate and medians.get(other) else "-")
            shown = ", ".join(f"{result['rate']:.1f}" if "rate" in result else result["error"] for result in rounds)
            lines.append(f"| {algorithm} | {system} | " + " | ".join(cells) + f" | {shown} |")
    if "sac" in results:
        rates = {system: statistics.median(r["rate"] for r in rounds if "rate" in r)
                 for system, rounds in results["sac"].items() if any("rate" in r for r in rounds)}
        lines += ["", "SAC against LeanRL's 725 env steps/s (compiled, CUDA graphs, H100): "
                  + ", ".join(f"{system} {rate / LEANRL_SAC:.2f}x" for system, rate in rates.items())]
    return "\n".join(lines)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="auto", help="cuda, cuda:N, cpu or auto (default)")
    parser.add_argument("--algorithms", default="sac,td3,ppo")
    parser.add_argument("--systems", default=",".join(SYSTEMS))
    parser.add_argument("--rounds", type=int, default=1)
    parser.add_argument("--end", type=int, default=7000, help="off-policy window end (env steps)")
    parser.add_argument("--segments", type=int, default=3, help="PPO segments of 4096 steps (at least 2)")
    parser.add_argument("--compile", default="default", help="tonic_trl-compiled's torch.compile mode: default "
                                                             "or reduce-overhead (CUDA graphs on CUDA)")
    parser.add_argument("--threads", type=int, default=1, help="torch threads per process")
    parser.add_argument("--timeout", type=float, default=900, help="seconds per measurement")
    parser.add_argument("--budget", type=float, help="seconds for the whole run: later measurements are skipped")
    parser.add_argument("--paths-rounds", type=int, default=6,
                        help="rounds of speed_device_paths.py, run first, shown after the table (0: not run)")
    parser.add_argument("--output", help="also write the table to this markdown file")
    parser.add_argument("--child", nargs=2, help=argparse.SUPPRESS)
    args = parser.parse_args()
    sys.path.insert(0, ROOT)
    from tonic_trl import devices
    args.device = str(devices.resolve(args.device))
    if args.child:
        import torch
        torch.set_num_threads(args.threads)
        print(json.dumps(child(*args.child, args.device, args.compile, args.end, args.segments)))
        return
    algorithms, systems = args.algorithms.split(","), args.systems.split(",")
    results = {algorithm: {system: [] for system in systems if algorithm == "ppo" or system not in PPO_ONLY}
               for algorithm in algorithms}
    start = time.perf_counter()
    paths = device_paths(args) if args.paths_rounds > 0 else None
    if paths is not None:
        print(paths, flush=True)
    for round_ in range(args.rounds):
        eager = [(algorithm, system) for algorithm in algorithms for system in results[algorithm]
                 if "compiled" not in system]
        compiled = [(algorithm, system) for algorithm in algorithms for system in results[algorithm]
                    if "compiled" in system]
        for algorithm, system in eager + compiled:
            if args.budget is not None and time.perf_counter() - start > args.budget:
                result = {"error": f"skipped (past the {args.budget:.0f} s budget)"}
            else:
                result = measure(algorithm, system, args)
            results[algorithm][system].append(result)
            shown = f"{result['rate']:.1f} env steps/s" if "rate" in result else f"failed: {result['error']}"
            print(f"round {round_ + 1} {algorithm} {system}: {shown}", flush=True)
    text = "\n".join([f"Device: {args.device}, {device_name(args.device)}; {args.threads} torch thread(s) per "
                      f"process; off-policy window 5500->{args.end}, PPO {args.segments} segments (steady: after "
                      f"the first); compile mode {args.compile}; {args.rounds} round(s).", "",
                      table(results, algorithms)])
    if paths is not None:
        text += "\n\n" + paths
    print("\n" + text)
    if args.output:
        with open(args.output, "w") as file:
            file.write(text + "\n")


if __name__ == "__main__":
    main()
