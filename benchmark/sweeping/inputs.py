"""The sweep's input: seeds, agent and environment names or snippets, run folder names;
anything wrong is a `BadInput`, printed as one line."""

import difflib
import os
import re

_IDENTIFIER = re.compile(r"^[A-Za-z_]\w*$")
_ENV_NAME = re.compile(r"^[\w.:/-]+$")  # no brackets, quotes or spaces: a name, not a snippet
_LABELLED = re.compile(r"^([\w.+-]+)=(.+)$", re.S)
_FOLDER = re.compile(r"^[\w.+-]+$")


class BadInput(Exception):
    """Printed as one line `Error: ...`; exit code 2."""


def parse_seeds(texts):
    """'0-9', '0,2,5', '0-2,7' (several arguments add up) -> [seeds], in order, without repeats."""
    seeds = []
    for text in texts:
        for item in filter(None, (part.strip() for part in str(text).split(","))):
            match = re.fullmatch(r"(\d+)(?:-(\d+))?", item)
            if not match:
                raise BadInput(f"--seeds {text!r}: {item!r} is not a seed or a range like 0-9")
            start = int(match.group(1))
            stop = start if match.group(2) is None else int(match.group(2))
            if stop < start:
                raise BadInput(f"--seeds {text!r}: the range {item} is empty (its end is before its start)")
            seeds += [seed for seed in range(start, stop + 1) if seed not in seeds]
    if not seeds:
        raise BadInput(f"--seeds {' '.join(map(str, texts))!r} gives no seed")
    return seeds


def _split_label(text):
    match = _LABELLED.match(text)
    if match:
        return match.group(1), match.group(2)
    return None, text


def _close(name, names):
    close = difflib.get_close_matches(name, names, n=3, cutoff=0.5)
    return f"; did you mean {', '.join(close)}?" if close else ""


def agent_names():
    import tonic_trl.agents
    from tonic_trl.agents import Agent
    return sorted(name for name in dir(tonic_trl.agents) if not name.startswith("_")
                  and isinstance(getattr(tonic_trl.agents, name), type)
                  and issubclass(getattr(tonic_trl.agents, name), Agent)
                  and getattr(tonic_trl.agents, name) is not Agent)


def agent_snippet(text):
    """A name in tonic_trl.agents -> its snippet; anything else is a snippet already."""
    if not _IDENTIFIER.match(text):
        return text
    names = agent_names()
    if text not in names:
        raise BadInput(f"unknown agent {text!r}{_close(text, names)} (tonic_trl.agents has "
                       f"{', '.join(names)}; or pass a snippet such as 'tonic_trl.agents.NormalRandom()')")
    return f"tonic_trl.agents.{text}()"


def env_snippet(text):
    """An env name -> (snippet, suite); a snippet -> (snippet, None)."""
    if not _ENV_NAME.match(text):
        return text, None
    if re.search(r"BulletEnv-v\d+$", text):
        return f'tonic_trl.envs.Bullet("{text}")', "Bullet"
    if re.search(r"-v\d+$", text):
        return f'tonic_trl.envs.Gym("{text}")', "Gym"
    if re.fullmatch(r"[a-z][a-z0-9_]*-[a-z][a-z0-9_]*", text):
        return f'tonic_trl.envs.ControlSuite("{text}")', "ControlSuite"
    raise BadInput(f"can't tell which suite the env {text!r} is from: gymnasium names end in -v<N>, "
                   "ControlSuite ones are domain-task; or pass a snippet such as "
                   f"\"tonic_trl.envs.Gym('{text}')\"")


def check_env_name(name, suite):
    """Checks a name against its suite's registry, without building the env."""
    if suite == "ControlSuite":
        from tonic_trl.envs.control_suite import check_task, split_name
        try:
            check_task(*split_name(name))
        except (ValueError, ImportError) as error:
            raise BadInput(str(error)) from None
        return
    import gymnasium
    if suite == "Bullet":
        try:
            import pybullet_envs_gymnasium  # noqa: F401  (registers the Bullet envs)
        except ImportError as error:
            raise BadInput(f"{name} needs pybullet: pip install pybullet-envs-gymnasium ({error})") from None
    try:
        gymnasium.spec(name)
    except gymnasium.error.Error:
        names = [key for key in gymnasium.envs.registry if suite != "Bullet" or "Bullet" in key]
        raise BadInput(f"unknown {'Bullet' if suite == 'Bullet' else 'gymnasium'} env {name!r}"
                       f"{_close(name, names)}") from None


def _folder_name(text, what):
    name = text.replace("/", "_").replace(os.sep, "_")
    if not _FOLDER.match(name) or name in (".", ".."):
        raise BadInput(f"{what} {text!r} can't name a folder: use letters, digits, '.', '_', '+', '-'")
    return name


def resolve(args):
    """Validates every input before anything runs; returns (agents, envs, max_steps), where
    agents and envs are lists of (folder name, snippet)."""
    from tonic_trl import train
    scope = train.namespace()
    try:
        train.execute("header", args.header, scope)
        suffix = f"-{args.parallel}x{args.sequential}" if (args.parallel, args.sequential) != (1, 1) else ""
        agents = []
        for text in args.agents:
            label, text = _split_label(text)
            snippet = agent_snippet(text)
            agent = train.evaluate("agents", snippet, scope)
            from tonic_trl.agents import Agent
            if not isinstance(agent, Agent):
                raise BadInput(f"--agents {snippet!r} gave a {type(agent).__name__}, not a tonic_trl agent")
            agents.append((_folder_name(label or agent.name + suffix, "the agent name"), snippet))
        envs = []
        for text in args.environments:
            label, text = _split_label(text)
            snippet, suite = env_snippet(text)
            if suite is not None:
                check_env_name(text, suite)
                name = text
            else:
                env = train.evaluate("environments", snippet, scope)
                from torchrl.envs import EnvBase
                try:
                    if not isinstance(env, EnvBase):
                        raise BadInput(f"--environments {snippet!r} gave a {type(env).__name__}, "
                                       "not a TorchRL env")
                    name = getattr(env, "name", None) or type(env).__name__
                finally:
                    close = getattr(env, "close", None)
                    if close is not None:
                        close()
            envs.append((_folder_name(label or name, "the env name"), snippet))
        trainer = train.evaluate("trainer", args.trainer, scope)
    except train.UserError as error:
        raise BadInput(str(error)) from None
    max_steps = getattr(trainer, "max_steps", None)
    if not isinstance(max_steps, int):
        raise BadInput(f"--trainer {args.trainer!r} gave a {type(trainer).__name__} without an "
                       "integer max_steps: can't tell when a run is complete")
    for kind, pairs in ("agents", agents), ("environments", envs):
        names = [name for name, _ in pairs]
        for name in names:
            if names.count(name) > 1:
                raise BadInput(f"two --{kind} share the folder name {name!r}: give them labels, "
                               f"e.g. --{kind} 'A={pairs[0][1]}'")
    return agents, envs, max_steps
