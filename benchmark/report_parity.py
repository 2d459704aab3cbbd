"""The parity page (benchmark/results/parity.md): tonic_trl against the original Tonic v0.3, built
from the logs of benchmark/data by `python -m benchmark.report parity --write`. Its numbers are
computed here from the logs, but for the few findings marked as measured outside them."""

import numpy as np

from benchmark import logs
from benchmark.logs import interval, number
from benchmark.report_learning import GENERATED, WARM_UP, Runs, claim, failures, listed, seeds_text, span, wrap

# (agent, env, Tonic's --steps and --epoch_steps, tonic_trl's runs, Tonic's runs, plot)
PAIRS = [
    ("TRPO", "InvertedDoublePendulum-v5", 300000, None, "4d6d19f, Intel", "Intel",
     "parity_InvertedDoublePendulum-v5.png"),
    ("PPO", "Walker2d-v5", 500000, None, "5fb535d, Intel", "Intel", "parity_Walker2d-v5.png"),
    ("TD3", "HalfCheetah-v5", 100000, 10000, "841f7d7, Intel (beside Tonic's, at the same time)", "Intel",
     "parity_HalfCheetah-v5_TD3.png"),
    ("SAC", "HalfCheetah-v5", 100000, 10000, "seeds 0-4 841f7d7, Intel; 5-9 24ad5a8, Zen 5",
     "seeds 0-2 Intel, 3-9 Zen 5", "parity_HalfCheetah-v5_SAC.png"),
    ("D4PG", "cartpole-swingup", 150000, 10000, "seeds 0-2 dbd757b, 3-4 4e2b879, Intel",
     "seeds 0 and 3 Intel, 1, 2 and 4 Zen 5", "parity_cartpole-swingup_D4PG.png"),
]
# The variants next to a pair: (env, system, label, runs, plot).
VARIANTS = {
    "PPO": [("Walker2d-v5", "PPO-rawactor", "tonic_trl, actor on raw observations", "e7a5851, Zen 5",
             "parity_Walker2d-v5_rawactor.png")],
    "SAC": [("HalfCheetah-v5", "SAC-rawactor", "tonic_trl, actor on raw observations",
             "seeds 0-4 on 2026-12-21, 5-9 24ad5a8, Zen 5", None),
            ("HalfCheetah-v5", "SB3-SAC-matched", "SB3, matched to Tonic's SAC", "Zen 5", None)],
}
TONIC_SOURCE = "github fabiopardo/tonic, commit 0e20c89, \"v0.3\""


def percent(ours, theirs):
    return f"{abs(ours / theirs - 1):.1%}"


def summary_row(pair, label, runs, tonic=None):
    stats = logs.summary(runs.finals)
    lost = [runs.seeds[index] for index in logs.failed(runs.finals)]
    verdict = "" if tonic is None else logs.parity(stats, logs.summary(tonic.finals))
    return (f"| {pair} | {label} | {len(runs.seeds)} | {listed(runs.steps, lambda step: f'{step:,}')} | "
            f"{listed(runs.finals)} | {number(stats['mean'])} {interval(*stats['mean_ci'])} | "
            f"{number(stats['iqm'])} {interval(*stats['iqm_ci'])} | "
            f"{len(lost)}{f' ({seeds_word(lost)})' if lost else ''} | {verdict} |")


def seeds_word(seeds):
    return f"seed{'s' if len(seeds) > 1 else ''} {seeds_text(seeds)}"


def iqm_text(runs):
    stats = logs.summary(runs.finals)
    return f"{number(stats['iqm'])} {interval(*stats['iqm_ci'])}"


def verdict_text(ours, tonic):
    return logs.parity(logs.summary(ours.finals), logs.summary(tonic.finals))


def commands(agent, env, steps, epoch_steps, ours):
    epoch = f" --epoch_steps {epoch_steps}" if epoch_steps else ""
    lines = [f"    python -m benchmark.peers.tonic_sweep TONIC_SOURCE --agents {agent} --environments {env} "
             f"--steps {steps}{epoch} --seeds 0-{len(ours.seeds) - 1} --work WORK"]
    if agent == "D4PG":  # tonic_trl's seeds are learn_off_policy.py's (learning_off_policy.md)
        lines.append("    python benchmark/learn_off_policy.py run --only cartpole --root RUNS")
    else:
        lines.append(f"    python -m benchmark.sweep --agents {agent} --environments {env} "
                     f"--seeds 0-{len(ours.seeds) - 1} --workers 1 --threads 1 --root RUNS "
                     f"--trainer \"{ours.configs[0]['trainer']}\"")
    return lines


def trpo_findings(ours, tonic):
    at_ours = Runs(tonic.env, tonic.system, until=ours.steps[-1])
    last = next(iter(at_ours.runs.values()))[0][-1]
    best = max(max(scores) for runs in (ours, tonic) for _, scores in runs.runs.values())
    return [f"- tonic_trl's runs end at {ours.steps[-1]:,} steps: its collector gathers whole 4,096-step segments, "
            f"so a 15th epoch would end past the {tonic.steps[-1]:,}-step budget (`Trainer(final_epoch=True)`, "
            f"added after these runs, logs such a partial epoch). Against Tonic's row at {last:,} steps (IQM "
            f"{iqm_text(at_ours)}), the verdict is: parity {verdict_text(ours, at_ours)}.",
            f"- The best evaluations reach {number(best)}, the 1,000-step limit's maximum, and a late evaluation "
            "is either about that or one fall, so single rows are noisy in both libraries."]


def ppo_findings(ours, tonic):
    above = [seed for seed, final in zip(ours.seeds, ours.finals) if final > tonic.finals.max()]
    under = [(seed, final) for seed, final in zip(ours.seeds, ours.finals) if final <= tonic.finals.max()]
    best_seed = tonic.seeds[int(np.argmax(tonic.finals))]
    under_text = "; ".join(f"seed {seed} ends at {number(final)}" for seed, final in under)
    pairs = len(ours.seeds) * len(tonic.seeds)
    means = []
    for runs in (ours, tonic):
        iterations = [value for seed in runs.seeds for value in runs.column(seed, "actor/iterations")]
        kl = [value for seed in runs.seeds for value in runs.column(seed, "actor/kl")]
        std = np.array([runs.column(seed, "actor/std") for seed in runs.seeds])
        means.append((np.mean(iterations), np.mean(kl), std[:, 0].mean(), std[:, -1].mean()))
    (our_iterations, our_kl, our_std0, our_std1), (iterations, kl, std0, std1) = means
    raw = Runs("Walker2d-v5", "PPO-rawactor")
    below = [seed for seed, final in zip(raw.seeds, raw.finals) if final < ours.finals.min()]
    return [f"- tonic_trl's IQM is {logs.summary(ours.finals)['iqm'] / logs.summary(tonic.finals)['iqm']:.1f}x "
            f"Tonic's. {len(above)} of {len(ours.seeds)} tonic_trl seeds end above every Tonic seed; {under_text}, "
            f"under Tonic's best, seed {best_seed} at {number(tonic.finals.max())}. "
            f"Tonic is ahead in {logs.pairs_ahead(ours.finals, tonic.finals)} of the {pairs} (tonic_trl, Tonic) pairs "
            f"of finals (exact one-sided rank-sum p = {logs.rank_sum_p(ours.finals, tonic.finals):.3f}).",
            f"- The optimization behaves alike: over all epochs the actor takes {our_iterations:.1f} of its 80 "
            f"iterations per segment in tonic_trl and {iterations:.1f} in Tonic before the KL stop, at a mean "
            f"approximate KL of {our_kl:.4f} and {kl:.4f}, and its std decays from {our_std0:.2f} to "
            f"{our_std1:.2f} and from {std0:.2f} to {std1:.2f}. What differs is what an update learns.",
            claim(verdict_text(raw, tonic) != "missed" and logs.summary(raw.finals)["iqm_ci"][1]
                  < logs.summary(ours.finals)["iqm"] and len(below) >= len(raw.seeds) - 1,
                  f"- **The cause: Tonic v0.3's torch actor reads raw observations** (next section). tonic_trl "
                  f"rerun with its actor on raw observations (`benchmark/peers/raw_actor.py`'s `ppo_model`, the "
                  f"critic still normalized) lands on Tonic's curve: IQM {iqm_text(raw)} against Tonic's "
                  f"{iqm_text(tonic)} (parity {verdict_text(raw, tonic)}); {len(below)} of its {len(raw.seeds)} "
                  "seeds end below every default seed. So the actor's normalization explains the whole gap, and "
                  "the default keeps it, as Tonic's TensorFlow backend (which ran the paper's benchmark) and its "
                  "reference do."),
            f"- tonic_trl's rows fall at 20,480-step multiples (whole segments) and its last at "
            f"{ours.steps[-1]:,}, against 20,000 and {tonic.steps[-1]:,}: "
            f"{ours.steps[-1] / tonic.steps[-1] - 1:.1%} more data."]


def td3_findings(ours, tonic):
    seconds = [sum(runs.column(seed, "train/seconds")[-1] for seed in runs.seeds) for runs in (ours, tonic)]
    return [f"- tonic_trl's IQM is {percent(logs.summary(ours.finals)['iqm'], logs.summary(tonic.finals)['iqm'])} "
            f"{'above' if logs.summary(ours.finals)['iqm'] > logs.summary(tonic.finals)['iqm'] else 'under'} Tonic's.",
            f"- The two libraries' seeds ran side by side, so their times compare: {seconds[0]:,.0f} s of "
            f"`train/seconds` for tonic_trl's five against {seconds[1]:,.0f} s for Tonic's "
            f"({seconds[1] / seconds[0]:.2f}x, on a loaded host; `speed_walker.md` has the speed measurement)."]


def sac_findings(ours, tonic):
    first, rest = [seed for seed in ours.seeds if seed < 5], [seed for seed in ours.seeds if seed >= 5]
    ours5, tonic5 = Runs(ours.env, ours.system, seeds=first), Runs(tonic.env, tonic.system, seeds=first)
    tonic_rest = Runs(tonic.env, tonic.system, seeds=rest)
    ours_rest = Runs(ours.env, ours.system, seeds=rest)
    ours_iqm, tonic_iqm = logs.summary(ours.finals)["iqm"], logs.summary(tonic.finals)["iqm"]
    raw, sb3 = Runs(ours.env, "SAC-rawactor"), Runs(ours.env, "SB3-SAC-matched")
    raw_iqm, sb3_iqm = logs.summary(raw.finals)["iqm"], logs.summary(sb3.finals)["iqm"]
    up = sum(r > d for r, d in zip(raw.finals, ours.finals))
    at_40k = {runs: [scores[steps.index(40000)] for steps, scores in runs.runs.values()] for runs in (ours, sb3)}
    return [f"- tonic_trl's IQM is {percent(ours_iqm, tonic_iqm)} under Tonic's. With seeds 0-4 alone parity is "
            f"{verdict_text(ours5, tonic5)} (IQM {iqm_text(ours5)} against {iqm_text(tonic5)}); seeds 5-9 end "
            f"lower in Tonic (mean {number(tonic_rest.finals.mean())} against {number(tonic5.finals.mean())}) and "
            f"about the same in tonic_trl ({number(ours_rest.finals.mean())} against {number(ours5.finals.mean())}), "
            f"so that gap was mostly seed noise. The finals range over {number(tonic.finals.min())}-"
            f"{number(tonic.finals.max())} in Tonic and {number(ours.finals.min())}-{number(ours.finals.max())} "
            "in tonic_trl.",
            f"- With the actor on raw observations, as Tonic v0.3's torch actor reads them "
            f"(`benchmark/peers/raw_actor.py`'s `sac_model`), the IQM is {percent(raw_iqm, ours_iqm)} "
            f"{'above' if raw_iqm > ours_iqm else 'under'} the default's and {percent(raw_iqm, tonic_iqm)} "
            f"{'above' if raw_iqm > tonic_iqm else 'under'} Tonic's (parity {verdict_text(raw, tonic)}); seed by "
            f"seed it ends above the default on {up} of {len(raw.seeds)}. "
            + claim(ours_iqm < raw_iqm < tonic_iqm and verdict_text(raw, ours) != "missed",
                    "So the actor's input explains part of the gap, not shown to be significant, and the default "
                    "stays normalized (Tonic's intent, and much better for PPO on Walker2d-v5)."),
            f"- One batch update equals Tonic's from the same state once our actor reads raw observations: "
            "`TONIC_SOURCE=<tonic source> python -m pytest tests/test_tonic_adapter.py -k sac_batch` feeds both "
            "libraries the same weights, statistics, batch and noise, and compares losses and updated weights.",
            f"- Against SB3's SAC set as close to Tonic's as SB3 allows (`benchmark/learn_sac_mpo.py`'s "
            f"`matched_sb3_sac`: alpha 0.2, batch 100, 50 updates every 50 steps from 10k, uniform actions until "
            f"20k; SB3 has no observation normalizer), tonic_trl's IQM is {percent(ours_iqm, sb3_iqm)} higher "
            f"(SB3 {iqm_text(sb3)}); the lowest tonic_trl seed ({number(ours.finals.min())}) ends "
            f"{'above' if ours.finals.min() > sb3.finals.max() else 'under'} SB3's best ({number(sb3.finals.max())}). "
            f"The curves part early: at 40k steps SB3's seeds are at {number(min(at_40k[sb3]))}-"
            f"{number(max(at_40k[sb3]))}, tonic_trl's at {number(min(at_40k[ours]))}-{number(max(at_40k[ours]))}."]


def d4pg_findings(ours, tonic):
    lost = [failures(ours), failures(tonic)]
    good = [final for runs in (ours, tonic) for index, final in enumerate(runs.finals)
            if index not in logs.failed(runs.finals)]
    counts = (f"Each library fails {len(lost[0])}" if len(lost[0]) == len(lost[1]) else
              f"tonic_trl fails {len(lost[0])} and Tonic {len(lost[1])}")
    rows = [f"| {label} | {seed} | {number(min(scores))}-{number(max(scores))} | {span(min(actions), max(actions))} |"
            for label, seeds in zip(("tonic_trl", "Tonic"), lost) for seed, scores, actions in seeds]
    return [f"- {counts} seeds of {len(ours.seeds)}; the others end at {number(min(good))}-{number(max(good))}. "
            f"The failed seeds' test scores and test action means once the policy acts (after Tonic's "
            f"{WARM_UP:,}-step uniform warm-up; a mean of +1.00 or -1.00 is an actor pinned at a bound):", "",
            f"| library | failed seed | test scores after {WARM_UP:,} steps | test action mean after {WARM_UP:,} "
            "steps |", "|---|---:|---|---|", *rows]


FINDINGS = {"TRPO": trpo_findings, "PPO": ppo_findings, "TD3": td3_findings, "SAC": sac_findings,
            "D4PG": d4pg_findings}


def page():
    table = ["| pair | system | seeds | env steps | final, per seed | mean [95% CI] | IQM [95% CI] | failed seeds "
             "| parity with Tonic |", "|---|---|---:|---:|---|---|---|---|---|"]
    sections, where = [], ["| pair | system | commit, host |", "|---|---|---|"]
    met = 0
    for agent, env, steps, epoch_steps, our_runs, tonic_runs, plot in PAIRS:
        ours, tonic = Runs(env, agent), Runs(env, f"Tonic-{agent}")
        pair = f"{agent}, {env}"
        table += [summary_row(pair, "tonic_trl", ours, tonic), summary_row(pair, "Tonic", tonic)]
        where += [f"| {pair} | tonic_trl | {our_runs} |", f"| {pair} | Tonic | {tonic_runs} |"]
        for variant_env, system, label, runs_where, _ in VARIANTS.get(agent, []):
            variant = Runs(variant_env, system)
            table.append(summary_row(pair, label, variant, None if system.startswith("SB3") else tonic))
            where.append(f"| {pair} | {label} | {runs_where} |")
        met += verdict_text(ours, tonic) != "missed"
        sections += [f"### {agent} on {env}: parity {verdict_text(ours, tonic)}", "",
                     f"tonic_trl IQM {iqm_text(ours)} against Tonic's {iqm_text(tonic)}.", "",
                     *commands(agent, env, steps, epoch_steps, ours), "", *FINDINGS[agent](ours, tonic), "",
                     f"![{agent} on {env}]({plot})", ""]
        for _, _, label, _, variant_plot in VARIANTS.get(agent, []):
            if variant_plot:
                sections += [f"![{agent} on {env}, {label}]({variant_plot})", ""]
    lines = ["# Parity with the original Tonic (v0.3, PyTorch backend)", "", GENERATED.format(name="parity"), "",
             "Each pair runs each library's default agent and default Trainer (but the step budget and, where "
             "given, the epoch length) on one torch thread, the same seeds. Parity: tonic_trl's IQM of the final "
             "scores is at least Tonic's minus 5%, or the two IQMs' 95% CIs overlap. A failed seed ends under "
             "half its library's best. IQM and CIs are `tonic_trl.plot`'s (the mean of the middle half of the "
             "seeds; a percentile bootstrap over seeds, 2,000 resamples, seed 0): `python -m tonic_trl.plot "
             "--paths benchmark/data/<env> --summary --statistic iqm --interval ci` gives the same.", "",
             *table, "", f"{met} of {len(PAIRS)} pairs meet parity. The speed against Tonic, agent by agent on "
             "walker-walk, is on [`speed_walker.md`](speed_walker.md).", "",
             "## How the original Tonic is run", "",
             f"Tonic's source ({TONIC_SOURCE}) stays outside the repository. `benchmark/peers/tonic_v03.py SOURCE "
             "-- TRAIN_FLAGS` runs Tonic's own `tonic.train` on its own builders, agents, replays and Trainer, "
             "after putting a stand-in `gym` into `sys.modules`: `gym.make` is gymnasium 1.x's env without its "
             "TimeLimit behind an old-API adapter, wrapped in an old-gym TimeLimit that Tonic's builder strips "
             "again, so Tonic counts episode lengths itself as with old gym (a fall is a termination, the time "
             "limit a reset; `tests/test_tonic_adapter.py`). numpy 2's removed `np.int`/`np.bool` are set back, "
             "and `termcolor` gets a stand-in. `benchmark/peers/tonic_sweep.py` runs Tonic's seeds one at a time "
             "and copies a run's `config.yaml` and `log.csv` into `benchmark/data/<env>/Tonic-<Agent>/<seed>/` "
             "only once it reached its budget.", "",
             "Where the runs ran (2-core hosts: an Intel Xeon guest until 2026-12-15, an AMD EPYC Zen 5 guest on "
             "2026-12-21; mujoco 4.0.1, dm-control 1.0.52 throughout). Identity logs of 3,000 to 12,288 steps "
             "showed each tonic_trl commit here learning exactly as main at e7a5851 (2026-12-21), time columns "
             "aside (measured then, not from the shipped logs):", "", *where, "",
             "## The pairs", "", *sections,
             "## The one default that differs: Tonic v0.3's torch actors read raw observations", "",
             "In Tonic v0.3, `torch/models/actors.py` (lines 128-129) calls "
             "`self.encoder.initialize(observation_space, observation_normalizer)`, but "
             "`ObservationEncoder.initialize` takes `action_space` second, so every torch actor's encoder gets no "
             "normalizer; the critics get it by keyword, and the TensorFlow backend, which ran the paper's "
             "benchmark, passes it to both. tonic_trl normalizes both, as `/work/shared/reference/tonic.md` "
             "says Tonic intends (`tests/test_tonic_adapter.py::test_tonics_torch_actors_see_raw_observations` "
             "pins Tonic's behaviour). It holds for every torch agent pair here. Otherwise the PPO code paths "
             "were read line by line and agree: the lambda-returns (no bootstrap at a fall), the standardized "
             "advantages, the clipped ratio with its KL stop at 0.015, the state-independent softplus scale, the "
             "normalizer's statistics merged after each update, the sampled test policy, and the env through the "
             "adapter. So do the defaults the other pairs depend on (the Trainer, `Buffer` and `Segment`, the "
             "n-step returns, every Adam learning rate, SAC's fixed alpha, the explorations).", "",
             "## The cartpole-swingup failures are the algorithm's", "",
             "A failed D4PG seed's tanh actor saturates in its first update phases into one constant action on "
             "the states it visits: the tanh passes no gradient there (in float32 its derivative is 0 beyond "
             "about |u| = 9), so the actor cannot follow its critic when the critic turns, and the pole never "
             "swings up. Measured outside the shipped logs (commit 4d6d19f, with scripts since deleted: git "
             "history has them): after the first update phase the failing seed 1's actor had a median pre-tanh "
             "|u| of 12 and its action at +1 on every visited state; after about ten phases (10,500 steps, seeds "
             "0-9) 6 of 10 of Tonic's actors and 4 of 10 of tonic_trl's acted at one bound on nearly every state, "
             "so Tonic's D4PG does it at least as often. The action path, from exploration to physics, is the "
             "same in both libraries (uniform warm-up, clip(actor + 0.1 N(0, 1)), the clipped action stored, "
             "tanh heads, the critic reading [normalized observation, action]); only their random streams "
             "differ, so only failure rates over seeds compare. A user who wants to avoid it departs from "
             "Tonic's defaults: a lower actor learning rate, a pre-tanh penalty, a longer warm-up, or clipped "
             "rather than squashed actions."]
    return "\n".join(wrap(lines)).rstrip() + "\n"
