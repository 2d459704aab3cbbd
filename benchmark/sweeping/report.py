"""The sweep's final table: each agent x environment's finished seeds and final score."""

import csv
import math
import os

from benchmark.sweeping.runs import state_of

def final_score(log, column):
    try:
        with open(log, newline="") as file:
            rows = list(csv.DictReader(file))
        return float(rows[-1][column])
    except (OSError, IndexError, KeyError, TypeError, ValueError):
        return math.nan


def table(specs, agents, envs, seeds, column):
    lines = [("environment", "agent", "seeds", f"{column} (last epoch, mean ± std over seeds)")]
    for env_name, _ in envs:
        for agent_name, _ in agents:
            group = [spec for spec in specs if spec["environment_name"] == env_name and spec["name"] == agent_name]
            finished = [spec for spec in group if state_of(spec)[0] == "done"]
            scores = [final_score(os.path.join(spec["root"], spec["rel"], "log.csv"), column) for spec in finished]
            scores = [score for score in scores if not math.isnan(score)]
            if scores:
                mean = sum(scores) / len(scores)
                std = math.sqrt(sum((score - mean) ** 2 for score in scores) / len(scores))
                score = f"{mean:.4g} ± {std:.3g}"
                if len(scores) < len(finished):
                    score += f" ({len(scores)} with a score)"
            else:
                score = "-"
            lines.append((env_name, agent_name, f"{len(finished)}/{len(seeds)}", score))
    widths = [max(len(line[index]) for line in lines) for index in range(3)]
    return "\n".join("  ".join(cell.ljust(width) for cell, width in zip(line[:3], widths)) + "  " + line[3]
                     for line in lines)
