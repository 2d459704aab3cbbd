"""What the three scripts (`train`, `play`, `plot`) share: their argument parser, the one-line
error report, the evaluation of the user's Python expressions after `--header`, and the reading
of a run's config.yaml.

Nothing here imports torch or TorchRL at module level, so that `--help` and a bad argument are
answered before they load (seconds); the functions that need them import them when called.
"""

import argparse
import difflib
import sys


class UserError(Exception):
    """Bad input: printed as one line, without a traceback."""


def report(kind, message):
    """One line `kind: message` on stderr (an Error, a Warning, a Note...): a message spanning
    lines is joined, and an exception without one is named. Stdout stays for the results."""
    text = " ".join(str(message).split()) or type(message).__name__
    print(f"{kind}: {text}", file=sys.stderr, flush=True)


class Parser(argparse.ArgumentParser):
    """argparse with the scripts' conventions: the description keeps its line breaks, and a bad
    argument is one `Error: ...` line naming the way to the help, with exit code 2 (as argparse)."""

    def __init__(self, prog, description, **options):
        super().__init__(prog=prog, description=description, formatter_class=argparse.RawDescriptionHelpFormatter,
                         **options)

    def problem(self, message):
        return f"{message} (see {self.prog} --help)"

    def error(self, message):
        report("Error", self.problem(message))
        sys.exit(2)


def describe(error):
    """An exception as one line: its type and first line, with close names for a misspelled
    attribute (`tonic_trl.agents.TD33` -> did you mean TD3?)."""
    text = f"{type(error).__name__}: {str(error).splitlines()[0] if str(error) else ''}"
    name, obj = getattr(error, "name", None), getattr(error, "obj", None)
    if isinstance(error, AttributeError) and name and obj is not None:
        close = difflib.get_close_matches(name, [n for n in dir(obj) if not n.startswith("_")], n=3)
        if close:
            text += f" (did you mean {', '.join(close)}?)"
    return text


def namespace():
    """The globals the expressions are evaluated in: tonic_trl, its agents and envs, and torchrl."""
    import torchrl
    import torchrl.envs

    import tonic_trl
    import tonic_trl.agents
    import tonic_trl.envs
    return {"tonic_trl": tonic_trl, "agents": tonic_trl.agents, "envs": tonic_trl.envs, "torchrl": torchrl}


def evaluate(flag, snippet, scope):
    """The value of the `--flag` expression `snippet`; a failure is a UserError naming the flag."""
    try:
        return eval(snippet, scope)
    except Exception as error:
        raise UserError(f"could not evaluate --{flag} {snippet!r}: {describe(error)}") from None


def execute(flag, snippet, scope):
    """Runs the `--flag` code `snippet` (none: nothing) in `scope`."""
    if snippet:
        try:
            exec(snippet, scope)
        except Exception as error:
            raise UserError(f"could not run --{flag} {snippet!r}: {describe(error)}") from None


def make_environment(flag, snippet, scope):
    """Evaluates an env expression; any TorchRL env is adapted for the agents (`envs.for_agents`)."""
    from torchrl.envs import EnvBase

    from tonic_trl.envs.wrap import for_agents
    env = evaluate(flag, snippet, scope)
    if not isinstance(env, EnvBase):
        raise UserError(f"--{flag} {snippet!r} gave a {type(env).__name__}, not a TorchRL env")
    try:
        return for_agents(env)
    except ValueError as error:
        env.close()
        raise UserError(f"--{flag} {snippet!r}: {error}") from None


def read_config(config_file):
    """A run's config.yaml as a dict; a file edited into invalid YAML is a UserError naming it."""
    import yaml
    try:
        with open(config_file) as file:
            config = yaml.safe_load(file)
    except yaml.YAMLError as error:
        mark = getattr(error, "problem_mark", None)
        where = f" (line {mark.line + 1}, column {mark.column + 1})" if mark is not None else ""
        problem = getattr(error, "problem", None) or type(error).__name__
        raise UserError(f"{config_file} is not valid YAML{where}: {problem}; fix it or restore it") from None
    except OSError as error:
        raise UserError(f"can't read {config_file}: {error.strerror or error}") from None
    if config is None:
        return {}
    if not isinstance(config, dict):
        raise UserError(f"{config_file} holds a {type(config).__name__}, not a tonic_trl run config")
    return config
