"""The learning pages of benchmark/results/ and the index of the shipped logs, built from
benchmark/data by `python -m benchmark.report NAME --write`. Every number on them is computed
here from the logs; the prose around them states no number of its own."""

import os
import textwrap

import numpy as np

from benchmark import logs
from benchmark.logs import number

GENERATED = ("Written by `python -m benchmark.report {name} --write` from the logs in `benchmark/data` "
             "(`tests/test_benchmark_report.py` checks that it is what the logs say). Score: "
             "`test/episode_score/mean`, the mean of the test episodes at the end of an epoch. "
             "Learning curves: `python -m tonic_trl.plot --paths benchmark/data/<env>`.")
HOSTS = ("The runs ran one torch thread each on this project's 2-core hosts (an Intel Xeon guest until "
         "2026-12-15, an AMD EPYC Zen 5 guest on 2026-12-21), with mujoco 4.0.1 and dm-control 1.0.52; "
         "`git log -- benchmark/data/<env>/<system>` gives the commit that shipped a run.")


class Runs:
    """The seeds of benchmark/data/<env>/<system> (or only `seeds`, each cut after step `until`) and
    what the tables read from them."""

    def __init__(self, env, system, target=None, seeds=None, until=None):
        self.env, self.system, self.target = env, system, target
        logged = logs.seeds_of(os.path.join(logs.DATA, env, system))
        self.seeds = [seed for seed in logged if seeds is None or seed in seeds]
        self.runs = {}
        for seed in self.seeds:
            steps, scores, _ = logged[seed]
            keep = len(steps) if until is None else sum(step <= until for step in steps)
            self.runs[seed] = (steps[:keep], scores[:keep])
        self.configs = {seed: logged[seed][2] for seed in self.seeds}
        self.finals = logs.finals(self.runs)
        self.bests = np.array([max(scores) for _, scores in self.runs.values()])
        self.steps = sorted({steps[-1] for steps, _ in self.runs.values()})
        self.firsts = [None if target is None else logs.first_reaching(steps, scores, target)
                       for steps, scores in self.runs.values()]
        self.reached = [seed for seed, first in zip(self.seeds, self.firsts) if first is not None]

    def column(self, seed, name):
        return logs.column_of(self.env, self.system, seed, name)

    def config_lines(self):
        """The agent and trainer each seed's config.yaml records, one line per distinct set."""
        configs = {}
        for seed, config in self.configs.items():
            if config:
                key = (config.get("header"), config["agent"], config["environment"], config["trainer"])
                configs.setdefault(key, []).append(seed)
        lines = []
        for (header, agent, environment, trainer), seeds in configs.items():
            which = "" if len(seeds) == len(self.seeds) else f" (seeds {seeds_text(seeds)})"
            header = f"--header {shell(header)} " if header else ""
            lines.append(f"- `{self.env}/{self.system}`{which}: `{header}--agent {shell(agent)} "
                         f"--environment {shell(environment)} --trainer {shell(trainer)}`")
        return lines


def wrap(lines, width=100):
    """The page's lines with its prose and bullets filled to `width`; tables, code and headings kept."""
    filled = []
    for line in lines:
        if not line or line[0] in "|#!" or line.startswith("    "):
            filled.append(line)
            continue
        indent = "  " if line.startswith("- ") else ""
        filled += textwrap.wrap(line, width, subsequent_indent=indent, break_long_words=False,
                                break_on_hyphens=False)
    return filled


def claim(supported, text):
    """`text`, a finding in words, if the logs support it; otherwise a page would state what its data
    no longer says, so the page is not written."""
    if not supported:
        raise ValueError(f"the logs no longer support this finding, rewrite it: {text}")
    return text


def plural(count, noun):
    return f"{count} {noun}{'' if count == 1 else 's'}"


def span(low, high, format="{:+.2f}"):
    return format.format(low) if low == high else f"{format.format(low)} to {format.format(high)}"


def shell(argument):
    """`argument` quoted for a shell line: single quotes unless it holds one."""
    return f'"{argument}"' if "'" in argument else f"'{argument}'"


def seeds_text(seeds):
    return ", ".join(str(seed) for seed in seeds)


def listed(values, format=number):
    return ", ".join("-" if value is None else format(value) for value in values)


def steps_text(values):
    return listed(values, lambda step: f"{step:,}")


TABLE = ["| env | system | seeds | env steps | target | first eval at target, per seed | final, per seed "
         "| final mean ± std | best, per seed |", "|---|---|---:|---:|---:|---|---|---|---|"]


def table(rows):
    lines = list(TABLE)
    for runs in rows:
        target = "" if runs.target is None else number(runs.target)
        lines.append(f"| {runs.env} | {runs.system} | {len(runs.seeds)} | {steps_text(runs.steps)} | {target} | "
                     f"{steps_text(runs.firsts) if runs.target is not None else ''} | {listed(runs.finals)} | "
                     f"{number(runs.finals.mean())} ± {number(runs.finals.std())} | {listed(runs.bests)} |")
    return lines


def curves(rows, heading="## Curves", level="###"):
    """Each run set's test scores per evaluation, one column per seed and their mean."""
    lines = [heading, "", "The test score at each evaluation, per seed."]
    for runs in rows:
        steps = sorted({step for logged, _ in runs.runs.values() for step in logged})
        lines += ["", f"{level} {runs.env}, {runs.system}", "",
                  "| steps | " + " | ".join(f"seed {seed}" for seed in runs.seeds) + " | mean |",
                  "|---:|" + "---:|" * (len(runs.seeds) + 1)]
        for step in steps:
            scores = [dict(zip(*runs.runs[seed])).get(step) for seed in runs.seeds]
            mean = "" if None in scores else number(np.mean(scores))
            cells = " | ".join("" if score is None else number(score) for score in scores)
            lines.append(f"| {step:,} | {cells} | {mean} |")
    return lines


def reached_text(runs):
    return f"{len(runs.reached)} of {len(runs.seeds)} seeds"


def header(title, name, intro):
    return [f"# {title}", "", GENERATED.format(name=name), "", *intro, "", HOSTS, ""]


def below_after(runs):
    """Evaluations under the target after each seed first reached it, and the lowest of them."""
    lows = [score for (steps, scores), first in zip(runs.runs.values(), runs.firsts) if first is not None
            for step, score in zip(steps, scores) if step > first and score < runs.target]
    return len(lows), (min(lows) if lows else None)


def on_policy_page():
    ppo, a2c, trpo = (Runs("InvertedPendulum-v5", agent, 950) for agent in ("PPO", "A2C", "TRPO"))
    lines = header("On-policy learning: PPO, A2C and TRPO on InvertedPendulum-v5", "learning_on_policy", [
        "Each agent with Tonic's defaults (4,096-step segments, 80 iterations, lambda 0.97, gamma 0.99, "
        "MLP(64, 64, tanh), Adam 3e-4 / 1e-3, MeanStd observation normalizer) and a shorter trainer; 5 "
        "sampled test episodes per epoch, the score at most 1,000.", "",
        "    nice -n 10 python benchmark/learn_on_policy.py run --root RUNS"])
    lines += table([ppo, a2c, trpo]) + [""] + ppo.config_lines() + a2c.config_lines() + trpo.config_lines() + [""]
    lines.append("Findings:")
    for runs in (ppo, trpo):
        dips, lowest = below_after(runs)
        later = (f", and {plural(dips, 'later evaluation')} of single seeds fall under it (lowest "
                 f"{number(lowest)})" if dips else "")
        lines.append(f"- {runs.system} reaches {number(runs.target)} on {reached_text(runs)}, first at "
                     f"{steps_text(runs.firsts)} steps{later}.")
    stds = [a2c.column(seed, "actor/std") for seed in a2c.seeds]
    actor_steps = a2c.steps[-1] // 4096
    ppo_std = np.mean([ppo.column(seed, "actor/std")[-1] for seed in ppo.seeds])
    lines.append(f"- A2C ends at {listed(a2c.finals)}: Tonic's A2C takes one actor step per 4,096-step segment, "
                 f"{actor_steps} in the run, so its actor's std only moves from {np.mean([s[0] for s in stds]):.3f} "
                 f"to {np.mean([s[-1] for s in stds]):.3f} (PPO's ends at {ppo_std:.2f}); Tonic's published A2C "
                 "curves ran for 5M steps.")
    backtracks = [step for seed in trpo.seeds for step in trpo.column(seed, "actor/backtrack_steps")]
    lines.append(f"- TRPO's line search took {min(backtracks):.1f} to {max(backtracks):.1f} backtracking steps per "
                 "update on average per epoch; with a 1-D action, its KL averaged over action dimensions (the "
                 "default, as Tonic's torch code) equals the summed one (Tonic's TensorFlow code).")
    lines += ["", *curves([ppo, a2c, trpo])]
    return "\n".join(wrap(lines)) + "\n"


WARM_UP = 20000  # Tonic's uniform actions before the policy acts (start_steps)


def failures(runs):
    """(seed, test scores, test action means) of each failed seed, from the evaluations once the policy acts."""
    lost = []
    for index in logs.failed(runs.finals):
        seed = runs.seeds[index]
        steps, scores = runs.runs[seed]
        late = [step > WARM_UP for step in steps]
        actions = runs.column(seed, "test/action/mean")
        lost.append((seed, [score for score, after in zip(scores, late) if after],
                     [action for action, after in zip(actions, late) if after]))
    return lost


def failure_text(runs):
    parts = [f"seed {seed} scores {number(min(scores))}-{number(max(scores))} with a test action mean of "
             f"{span(min(actions), max(actions))}" for seed, scores, actions in failures(runs)]
    return "; ".join(parts) or "no seed fails"


def off_policy_page():
    pendulum = [Runs("Pendulum-v1", agent, -250) for agent in ("DDPG", "TD3", "D4PG", "TD4")]
    cartpole = [Runs("cartpole-swingup", agent, 700) for agent in ("D4PG", "D4PG-PER", "TD4")]
    lines = header("Off-policy learning: DDPG, TD3, D4PG and TD4", "learning_off_policy", [
        "Pendulum-v1 with a short schedule (the first update phase at 1,000 steps, uniform actions until "
        "1,000; Tonic: 10,000 and 20,000), everything else Tonic's default; dm_control cartpole-swingup with "
        "Tonic's defaults. 5 deterministic test episodes per epoch.", "",
        "    python benchmark/learn_off_policy.py run --root RUNS [--only pendulum|cartpole]"])
    lines += table(pendulum + cartpole) + [""]
    for runs in pendulum + cartpole:
        lines += runs.config_lines()
    finals = np.array([runs.finals for runs in pendulum])  # [agent, seed]
    spread = (finals.max(axis=0) - finals.min(axis=0)).max()
    reached = sum(len(runs.reached) for runs in pendulum)
    latest = max(first for runs in pendulum for first in runs.firsts if first is not None)
    d4pg, per, td4 = cartpole
    pinned = all(min(abs(action) for action in actions) >= 0.99
                 for runs in (d4pg, td4) for _, _, actions in failures(runs))
    saturated = claim(pinned, "The failed seeds are a tanh actor saturated into one constant action: once the policy "
                      f"acts (after the {WARM_UP:,}-step uniform warm-up), D4PG's {failure_text(d4pg)}; TD4's "
                      f"{failure_text(td4)}. The original Tonic's D4PG fails the same way ([`parity.md`](parity.md)).")
    lines += ["", "Findings:",
              f"- Pendulum-v1: {reached} of {finals.size} runs reach -250, all by {latest:,} steps, and they end at "
              f"{number(finals.min())} to {number(finals.max())}. At the end the four agents differ by at most "
              f"{number(spread)} on one seed and the seeds by up to {number(np.ptp(finals.mean(axis=0)))}: a "
              "seed's test episodes start from the same states, and Pendulum's score depends mostly on them.",
              f"- cartpole-swingup: D4PG reaches 700 on {reached_text(d4pg)} (first at {steps_text(d4pg.firsts)}), "
              f"TD4 on {reached_text(td4)} (first at {steps_text(td4.firsts)}). {saturated}",
              f"- D4PG with prioritized replay, seed 0: first at 700 at {steps_text(per.firsts)}, final "
              f"{listed(per.finals)}, next to uniform sampling's {steps_text(d4pg.firsts[:1])} and "
              f"{listed(d4pg.finals[:1])} on the same seed; one seed shows that the sampler learns, not that it "
              "beats uniform sampling.", "", *curves(pendulum + cartpole)]
    return "\n".join(wrap(lines)) + "\n"


def sac_mpo_page():
    sac, auto, mpo = (Runs("Pendulum-v1", agent, -250) for agent in ("SAC", "SAC-auto", "MPO"))
    cartpole = Runs("cartpole-swingup", "MPO", 700)
    cheetah, sb3 = Runs("HalfCheetah-v5", "SAC", seeds=[0]), Runs("HalfCheetah-v5", "SB3-SAC")
    lines = header("SAC and MPO learning", "learning_sac_mpo", [
        "Pendulum-v1 with a short warm-up (the first update phase and, for SAC, the end of the uniform actions "
        "at 1,000 steps), cartpole-swingup and HalfCheetah-v5 with Tonic's defaults; 5 deterministic test "
        "episodes per epoch. SB3's SAC runs with its own defaults (batch 256, one update per step from step "
        "100, learned alpha), tested the same way on an env seeded apart.", "",
        "    nice -n 10 python benchmark/learn_sac_mpo.py run pendulum|pendulum-auto|cartpole|cheetah|cheetah-sb3 "
        "--root RUNS"])
    lines += table([sac, auto, mpo, cartpole, cheetah, sb3]) + [""]
    for runs in (sac, auto, mpo, cartpole, cheetah):
        lines += runs.config_lines()
    lines += ["- `HalfCheetah-v5/SB3-SAC`: `benchmark/learn_sac_mpo.py`'s `run_sb3`", "", "Findings:"]
    for runs in (sac, mpo):
        lines.append(f"- {runs.system} on Pendulum-v1 reaches -250 on {reached_text(runs)}, first at "
                     f"{steps_text(runs.firsts)} steps; finals {listed(runs.finals)}.")
    lines += [f"- `SAC(alpha=\"auto\")` (a learned entropy coefficient) first reaches -250 at "
              f"{steps_text(auto.firsts)} steps against {steps_text(sac.firsts)} for the default fixed alpha 0.2, "
              f"finals {listed(auto.finals)} against {listed(sac.finals)}: Pendulum is too easy to tell them apart.",
              f"- MPO on cartpole-swingup reaches 700 on {reached_text(cartpole)}, first at "
              f"{steps_text(cartpole.firsts)}; finals {listed(cartpole.finals)}.",
              f"- HalfCheetah-v5, seed 0, each library's defaults: tonic_trl's SAC ends at {listed(cheetah.finals)}, "
              f"SB3's at {listed(sb3.finals)}. SB3 set to Tonic's hyperparameters, 5 seeds, is on "
              "[`parity.md`](parity.md).", "",
              *curves([sac, auto, mpo, cartpole, cheetah, sb3])]
    return "\n".join(wrap(lines)) + "\n"


LUNAR_BUDGET = 1000000


def discrete_page():
    rows = [Runs("CartPole-v1", system, 475) for system in ("PPO", "SB3-PPO", "DQN", "SB3-DQN")]
    rows += [Runs("Pendulum-v1", "DecQN", -250)]
    rows += [Runs("LunarLander-v3", system, 200, until=LUNAR_BUDGET) for system in ("PPO", "PPO-gamma0.999")]
    rows += [Runs("cartpole-swingup", system, 700) for system in ("DecQN", "D4PG")]
    ppo, sb3_ppo, dqn, sb3_dqn, decqn, lunar, lunar_zoo, decqn_cartpole, d4pg = rows
    maze, maze_random = Runs("PointMaze_UMazeDense-v3", "SAC"), Runs("PointMaze_UMazeDense-v3", "UniformRandom")
    lines = header("Learning: discrete actions, Q-learning and dictionary observations", "learning_discrete", [
        "tonic_trl's agents with their defaults through `python -m benchmark.sweep` (the configs below), next to "
        "SB3's PPO and DQN with the RL Baselines3 Zoo's CartPole-v1 settings (`benchmark/learn_discrete.py`), "
        "tested like the Trainer: 5 episodes every 10,000 steps, greedy for DQN and DecQN, sampled for PPO. "
        f"The LunarLander-v3 rows count the evaluations within the {LUNAR_BUDGET:,}-step budget (their last "
        f"epoch ends at {Runs('LunarLander-v3', 'PPO').steps[-1]:,}).", "",
        "    nice -n 10 python -m benchmark.sweep --agents LABEL=AGENT --environments ENV --trainer TRAINER "
        "--seeds 0-2 --workers 1 --threads 1 --root RUNS",
        "    nice -n 10 python benchmark/learn_discrete.py sb3 DQN|PPO --seeds 0 1 2"])
    lines += table(rows) + [""]
    for runs in rows:
        lines += runs.config_lines()
    at_end = [seed for seed, final in zip(dqn.seeds, dqn.finals) if final >= dqn.target]
    lengths = [lunar.column(seed, "train/episode_length/mean")[len(lunar.runs[seed][0]) - 1] for seed in lunar.seeds]
    lines += ["", "Findings:",
              f"- PPO on CartPole-v1 reaches 475 on {reached_text(ppo)} (first at {steps_text(ppo.firsts)}); SB3's "
              f"tuned PPO (8 envs x 32 steps, 20 epochs, linear schedules) sooner, at {steps_text(sb3_ppo.firsts)}: "
              f"Tonic's 4,096-step segments make {ppo.steps[-1] // 4096} updates in {ppo.steps[-1]:,} steps.",
              f"- DQN on CartPole-v1 reaches 475 at some evaluation on {reached_text(dqn)} (first at "
              f"{steps_text(dqn.firsts)}), "
              + claim(len(at_end) < len(dqn.reached) and min(sb3_dqn.finals) < sb3_dqn.target <= max(sb3_dqn.bests),
                      f"but its greedy policy is unstable: at the last evaluation {len(at_end)} of {len(dqn.seeds)} "
                      f"seeds are above it (finals {listed(dqn.finals)}). SB3's DQN with the same Zoo "
                      f"hyperparameters behaves alike (finals {listed(sb3_dqn.finals)}): it is the "
                      "configuration's behaviour."),
              f"- DecQN (3 bins per action dimension, a 10,000-step uniform warm-up) on Pendulum-v1 reaches -250 on "
              f"{reached_text(decqn)}, first at {steps_text(decqn.firsts)}; final mean {number(decqn.finals.mean())}.",
              f"- PPO on LunarLander-v3 with Tonic's defaults (gamma 0.99, lambda 0.97) reaches 200 on "
              f"{reached_text(lunar)} (best {listed(lunar.bests)}), final mean {number(lunar.finals.mean())}; its "
              f"training episodes last {listed(lengths)} steps at the end, the lander hovering, which gamma 0.99 "
              f"barely penalizes. With the Zoo's gamma 0.999 and lambda 0.98 it reaches 200 on "
              f"{reached_text(lunar_zoo)} (first at {steps_text(lunar_zoo.firsts)}), final mean "
              f"{number(lunar_zoo.finals.mean())}.",
              f"- DecQN on cartpole-swingup reaches 700 on {reached_text(decqn_cartpole)} (first at "
              f"{steps_text(decqn_cartpole.firsts)}), final mean {number(decqn_cartpole.finals.mean())}; D4PG with "
              f"Tonic's defaults on {reached_text(d4pg)} (its failures: [`parity.md`](parity.md)).", "",
              "## Dictionary observations", "",
              "SAC with Tonic's defaults on PointMaze_UMazeDense-v3 (gymnasium-robotics) with dictionary "
              "observations, `observation_keys=[\"observation\", \"achieved_goal\", \"desired_goal\"]` (4 + 2 + 2 "
              "values, each key normalized on its own, concatenated in that order), next to uniform random "
              "actions; 5 deterministic test episodes every 5,000 steps.", ""]
    lines += table([maze, maze_random]) + [""] + maze.config_lines() + maze_random.config_lines()
    late = [np.mean(scores[-3:]) for _, scores in maze.runs.values()]
    late_random = [np.mean(scores[-3:]) for _, scores in maze_random.runs.values()]
    lines += ["", f"SAC learns from dictionary observations: its mean over the last three evaluations is "
              f"{listed(late)} per seed against {listed(late_random)} for uniform random actions. The dense reward "
              "is exp(-distance to the goal) per step over 300-step episodes, with start and goal drawn anew each "
              "episode, so 5 test episodes are a noisy estimate.", "",
              *curves([maze, maze_random], heading="### Curves", level="####"), "", *curves(rows)]
    return "\n".join(wrap(lines)) + "\n"


PIXEL_COLUMNS = ("critic/loss", "critic/q1", "actor/loss", "train/episode_score/mean", "test/episode_score/mean")


def pixels_page():
    drq = Runs("cartpole-balance", "DrQv2-cpu-2k")
    lines = header("Learning from pixels", "learning_pixels", [
        "DrQ-v2 (Yarats et al. 2021) on DeepMind Control from 84 x 84 pixels (3 RGB frames, action "
        "repeat 2), through `python -m benchmark.learn_pixels`. A step is an agent step (2 frames). On "
        "this project's CPU host MuJoCo renders through Mesa's software EGL at about 0.2 s a frame, so the "
        "run below is a short CPU run with a cut budget (batch 32, updates and the std schedule from "
        "step 500, a 2,000-step replay, one test episode per epoch): it shows the losses and values "
        "moving, not the paper's learning, whose cartpole-balance curve needs some 100,000 frames. The "
        "GPU command sized for a few minutes is in `benchmark/learn_pixels.py`; no device has run it "
        "yet. It ran on the AMD EPYC Zen 1 guest (2.0 GHz) at nice 19 beside timing runs. Atari PPO and "
        "DQN runs against CleanRL are not recorded yet.", "",
        "    OMP_NUM_THREADS=1 nice -n 19 python -m benchmark.learn_pixels --task cartpole-balance --steps 2000 "
        "--device cpu --batch-size 32 --seed-steps 500 --schedule-steps 2000 --replay-size 2000 --epoch-steps "
        "500 --test-episodes 1 --name cpu-2k"])
    lines += table([drq]) + [""] + drq.config_lines() + [""]
    for seed in drq.seeds:
        columns = {name: drq.column(seed, name) for name in ("train/steps", "train/seconds", *PIXEL_COLUMNS)}
        lines += [f"### cartpole-balance, DrQv2-cpu-2k, seed {seed}: each epoch's means", "",
                  "| steps | seconds | " + " | ".join(PIXEL_COLUMNS) + " |", "|---:|---:|" + "---:|" * len(PIXEL_COLUMNS)]
        for index, step in enumerate(columns["train/steps"]):
            cells = " | ".join(number(columns[name][index]) for name in PIXEL_COLUMNS)
            lines.append(f"| {int(step):,} | {columns['train/seconds'][index]:,.0f} | {cells} |")
        critic, q, test = (columns[name] for name in ("critic/loss", "critic/q1", "test/episode_score/mean"))
        lines += ["", claim(True, f"From the first epoch to the last the critic's loss went from {number(critic[0])} "
                  f"to {number(critic[-1])} and its Q from {number(q[0])} to {number(q[-1])}, while the test "
                  f"score went from {number(test[0])} (the initial actor) to {number(test[-1])}."), ""]
    return "\n".join(wrap(lines)) + "\n"


# Which page reads each shipped run folder (the rest: the sweep's basic agents on Pendulum-v1).
PAGE_OF = {"InvertedPendulum-v5": "learning_on_policy", "CartPole-v1": "learning_discrete",
           "LunarLander-v3": "learning_discrete", "PointMaze_UMazeDense-v3": "learning_discrete",
           "InvertedDoublePendulum-v5": "parity", "Walker2d-v5": "parity", "HalfCheetah-v5": "parity",
           "cartpole-swingup": "learning_off_policy", "cartpole-balance": "learning_pixels"}
PAGE_OF_RUN = {("Pendulum-v1", system): "learning_off_policy" for system in ("DDPG", "TD3", "D4PG", "TD4")}
PAGE_OF_RUN.update({("Pendulum-v1", system): "learning_sac_mpo" for system in ("SAC", "SAC-auto", "MPO")})
PAGE_OF_RUN.update({("Pendulum-v1", "DecQN"): "learning_discrete", ("cartpole-swingup", "MPO"): "learning_sac_mpo",
                    ("cartpole-swingup", "DecQN"): "learning_discrete", ("cartpole-swingup", "Tonic-D4PG"): "parity",
                    ("HalfCheetah-v5", "SB3-SAC"): "learning_sac_mpo"})


def baselines_page():
    lines = header("The shipped logs", "baselines", [
        "`benchmark/data` holds the `log.csv` (and, for tonic_trl's and Tonic's runs, the `config.yaml`) of "
        "every run of the benchmark that fits this project's 2-core hosts, no checkpoints. "
        "`python -m tonic_trl.plot --baselines all` draws them next to a user's runs. A rerun with the same "
        "seed repeats a log with the pinned simulator (`pip install -e \".[benchmark]\"`: mujoco 4.0.1, "
        "dm-control 1.0.52); a newer mujoco changes the MuJoCo tasks' trajectories in the last bits. "
        "`Tonic-*` runs are the original Tonic v0.3's, `SB3-*` Stable-Baselines3's."])
    lines += ["| env | system | seeds | env steps | final, per seed | final mean ± std | page |",
              "|---|---|---:|---:|---|---|---|"]
    for env in sorted(os.listdir(logs.DATA), key=str.lower):
        for system in sorted(os.listdir(os.path.join(logs.DATA, env)), key=str.lower):
            runs = Runs(env, system)
            page = PAGE_OF_RUN.get((env, system), PAGE_OF.get(env, "this page"))
            link = page if page == "this page" else f"[{page}]({page}.md)"
            lines.append(f"| {env} | {system} | {len(runs.seeds)} | {steps_text(runs.steps)} | {listed(runs.finals)} | "
                         f"{number(runs.finals.mean())} ± {number(runs.finals.std())} | {link} |")
    lines += ["", "The basic agents on Pendulum-v1 (Constant, NormalRandom, OrnsteinUhlenbeck, UniformRandom) "
              "ran through the sweep:", "",
              "    python -m benchmark.sweep --agents NormalRandom UniformRandom OrnsteinUhlenbeck Constant "
              "--environments Pendulum-v1 --seeds 0-2 --workers 1 --threads 1 --root RUNS --trainer "
              "\"tonic_trl.Trainer(steps=30000, epoch_steps=2000, save_steps=30000, show_progress=False)\"", "",
              "To ship a root's runs without their checkpoints:", "",
              "    rsync -a --include '*/' --include log.csv --include config.yaml --exclude '*' RUNS/ benchmark/data/"]
    return "\n".join(wrap(lines)) + "\n"


PAGES = {"learning_on_policy": on_policy_page, "learning_off_policy": off_policy_page,
         "learning_sac_mpo": sac_mpo_page, "learning_discrete": discrete_page, "learning_pixels": pixels_page,
         "baselines": baselines_page}
