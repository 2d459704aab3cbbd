"""Every speed question, one entry point: `python -m benchmark.speed SUITE [the suite's options]`.

    python -m benchmark.speed --list
    python -m benchmark.speed offpolicy --algorithm sac --rounds 3 --threads 1
    python -m benchmark.speed onpolicy --help

Each suite is a script of this folder, run as its own process with the options given after the
suite's name (its docstring has them and the commands behind each results page); this module
only names them, so a suite behaves exactly as its script does.
"""

import os
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
# suite -> (the command after the interpreter, what it measures)
SUITES = {
    "offpolicy": (["benchmark/speed_offpolicy.py"],
                  "SAC or TD3 on HalfCheetah-v5 against SB3 and hand-written loops (results/speed_offpolicy.md)"),
    "onpolicy": (["benchmark/speed_ppo.py"], "PPO against SB3 and a hand-written loop (results/speed_ppo.md)"),
    "env": (["benchmark/env_speed.py"], "the env stack and the collector against raw gymnasium (results/env_speed.md)"),
    "walker": (["-m", "benchmark.peers.speed_walker"],
               "every agent against the original Tonic on walker-walk (results/speed_walker.md)"),
    "device": (["-m", "benchmark.speed_gpu"], "one device (a GPU), eager and compiled (results/speed_gpu.md)"),
    "device-paths": (["-m", "benchmark.speed_device_paths"],
                     "the on-policy agents' device-side decisions against host reads"),
    "fast-layer": (["-m", "benchmark.speed_fast_layer"],
                   "what each trick of the fast layer buys, in one process (results/fast_layer.md)"),
    "threads": (["benchmark/threads.py"], "K runs at once: torch threads, SB3, Tonic (results/threads.md)"),
    "atari": (["benchmark/speed_atari.py"], "PPO on Atari against CleanRL's ppo_atari.py (results/speed_atari.md)"),
}


def usage():
    width = max(map(len, SUITES))
    return "\n".join(["usage: python -m benchmark.speed SUITE [options]  (SUITE --help: its options)", "",
                      *(f"  {name:<{width}}  {about}" for name, (_, about) in SUITES.items())])


def main(argv=None):
    argv = sys.argv[1:] if argv is None else list(argv)
    if not argv or argv[0] in ("-h", "--help", "--list"):
        print(usage())
        return 0
    if argv[0] not in SUITES:
        print(f"Error: no suite {argv[0]!r}; the suites: {', '.join(SUITES)}", file=sys.stderr)
        return 2
    entry = SUITES[argv[0]][0]
    entry = [os.path.join(ROOT, entry[0])] if len(entry) == 1 else entry  # (paths given stay the caller's)
    environment = dict(os.environ, PYTHONPATH=os.pathsep.join(filter(None, [ROOT, os.environ.get("PYTHONPATH")])))
    os.execve(sys.executable, [sys.executable, *entry, *argv[1:]], environment)


if __name__ == "__main__":
    sys.exit(main())
