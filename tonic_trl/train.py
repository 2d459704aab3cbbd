"""Trains an agent: `python -m tonic_trl.train --agent ... --environment ...`.

As in Tonic, `--agent`, `--environment`, `--test_environment` and `--trainer` are
Python expressions evaluated after the `--header` code, in a namespace where
`tonic_trl` is imported; the strings are recorded in config.yaml. `--path RUN`
resumes a run exactly from its last checkpoint (or `--checkpoint N`), continuing
its step counter and appending to its log.csv.
"""

import argparse
import contextlib
import difflib
import os
import platform
import subprocess
import sys

import yaml

from tonic_trl import checkpoint, seeding
from tonic_trl.envs.control_suite import RUN_PATH_VARIABLE


class UserError(Exception):
    """Bad input: printed as one line, without a traceback."""


def namespace():
    import torchrl
    import torchrl.envs

    import tonic_trl
    import tonic_trl.agents
    import tonic_trl.envs
    return {"tonic_trl": tonic_trl, "agents": tonic_trl.agents, "envs": tonic_trl.envs, "torchrl": torchrl}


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


def _describe(error):
    text = f"{type(error).__name__}: {str(error).splitlines()[0] if str(error) else ''}"
    name, obj = getattr(error, "name", None), getattr(error, "obj", None)
    if isinstance(error, AttributeError) and name and obj is not None:
        close = difflib.get_close_matches(name, [n for n in dir(obj) if not n.startswith("_")], n=3)
        if close:
            text += f" (did you mean {', '.join(close)}?)"
    return text


def evaluate(flag, snippet, scope):
    try:
        return eval(snippet, scope)
    except Exception as error:
        raise UserError(f"could not evaluate --{flag} {snippet!r}: {_describe(error)}") from None


def execute(flag, snippet, scope):
    if snippet:
        try:
            exec(snippet, scope)
        except Exception as error:
            raise UserError(f"could not run --{flag} {snippet!r}: {_describe(error)}") from None


def versions():
    import gymnasium
    import tensordict
    import torch
    import torchrl

    import tonic_trl
    found = {"python": platform.python_version(), "torch": str(torch.__version__),
             "torchrl": str(torchrl.__version__), "tensordict": str(tensordict.__version__),
             "gymnasium": str(gymnasium.__version__), "tonic_trl": tonic_trl.__version__}
    commit = source_commit(os.path.dirname(tonic_trl.__file__))
    if commit:
        found["tonic_trl_commit"] = commit
    return found


def source_commit(folder):
    """The git commit of a source checkout, with "+changes" when its tree differs from it;
    None outside a git checkout (an installed wheel) or without git."""
    try:
        def git(*arguments):
            return subprocess.run(["git", "-C", folder, *arguments], capture_output=True, text=True,
                                  timeout=10, check=True).stdout.strip()
        git("ls-files", "--error-unmatch", "__init__.py")  # the package is tracked, not in some other repo
        commit = git("rev-parse", "HEAD")
        changed = git("status", "--porcelain", "--untracked-files=no", ".")
    except (OSError, subprocess.SubprocessError):
        return None
    return commit + ("+changes" if changed else "")


def train(header=None, agent=None, environment=None, test_environment=None, trainer=None,
          before_training=None, after_training=None, parallel=1, sequential=1, seed=0, name=None,
          environment_name=None, checkpoint_name="last", path=None, wandb=False, command=None):
    """Everything `python -m tonic_trl.train` does, callable from Python."""
    arguments = dict(header=header, agent=agent, environment=environment, test_environment=test_environment,
                     trainer=trainer, before_training=before_training, after_training=after_training,
                     parallel=parallel, sequential=sequential, seed=seed, name=name,
                     environment_name=environment_name, checkpoint=checkpoint_name, path=path)
    checkpoint_file, resume_path = None, None
    if path is not None:
        config_file = os.path.join(path, "config.yaml")
        if not os.path.isfile(config_file):
            raise UserError(f"--path {path} has no config.yaml: not a tonic_trl run folder")
        try:
            with open(config_file) as file:
                config = yaml.safe_load(file) or {}
        except yaml.YAMLError as error:
            raise UserError(f"{config_file} is not valid YAML: {_describe(error)}") from None
        if agent is None and checkpoint_name != "none":
            try:
                checkpoint_file = checkpoint.find(path, checkpoint_name)
            except checkpoint.CheckpointError as error:
                raise UserError(str(error)) from None
            resume_path = path
        resolved = config.get("resolved", config)
        header = header or resolved.get("header")
        agent = agent or resolved.get("agent")
        trainer = trainer or resolved.get("trainer")
        test_environment = test_environment or resolved.get("test_environment")
        environment = environment or resolved.get("environment")
        if resume_path is not None:  # a resume continues the same run
            parallel, sequential = resolved.get("parallel", parallel), resolved.get("sequential", sequential)
            seed, name = resolved.get("seed", seed), resolved.get("name", name)
            environment_name = resolved.get("environment_name", environment_name)
    if agent is None:
        raise UserError("no agent: pass --agent, e.g. --agent 'tonic_trl.agents.UniformRandom()'")
    if environment is None:
        raise UserError("no environment: pass --environment, e.g. --environment 'tonic_trl.envs.Gym(\"Pendulum-v1\")'")
    test_environment = test_environment or environment
    trainer = trainer or "tonic_trl.Trainer()"
    if int(parallel) < 1 or int(sequential) < 1:
        raise UserError(f"--parallel and --sequential must be at least 1, not {parallel} and {sequential}")

    scope = namespace()
    execute("header", header, scope)
    from tonic_trl.envs import distribute
    with contextlib.ExitStack() as cleanup:  # envs, worker processes and wandb close on any exit
        environment_object = distribute(lambda: make_environment("environment", environment, scope),
                                        parallel, sequential)
        cleanup.callback(environment_object.close)
        test_environment_object = make_environment("test_environment", test_environment, scope)
        cleanup.callback(test_environment_object.close)
        agent_object = evaluate("agent", agent, scope)
        from tonic_trl.agents import Agent
        if not isinstance(agent_object, Agent):
            raise UserError(f"--agent {agent!r} gave a {type(agent_object).__name__}, not a tonic_trl agent")
        trainer_object = evaluate("trainer", trainer, scope)

        name = name or agent_object.name + (f"-{parallel}x{sequential}" if parallel != 1 or sequential != 1 else "")
        environment_name = environment_name or getattr(test_environment_object, "name", None) \
            or type(test_environment_object).__name__
        run_path = resume_path or os.path.join(environment_name, name, str(seed))
        os.environ[RUN_PATH_VARIABLE] = os.path.abspath(run_path)

        seeding.seed_globals(seed)
        environment_object.set_seed(seed)
        test_environment_object.set_seed(seeding.test_env_seed(seed))
        agent_object.initialize(environment_object.observation_spec, environment_object.action_spec,
                                seed=seeding.agent_seed(seed))

        config = {**arguments, "resolved": {
            "agent": agent, "environment": environment, "test_environment": test_environment,
            "trainer": trainer, "header": header, "name": name, "environment_name": environment_name,
            "seed": seed, "parallel": parallel, "sequential": sequential,
            "command": command or " ".join(sys.argv), "versions": versions()}}
        from tonic_trl.logger import Logger
        state = None
        if checkpoint_file is not None:
            try:
                state = checkpoint.load(checkpoint_file)
            except checkpoint.CheckpointError as error:
                raise UserError(str(error)) from None
        try:
            logger = Logger(run_path, config=None if resume_path else config, resume=resume_path is not None,
                            resume_step=None if state is None else state.get("trainer", {}).get("steps"), wandb=wandb)
        except FileExistsError:
            raise UserError(f"{run_path} already holds a run: resume it with --path {run_path}, "
                            "or pick another --name or --seed") from None
        cleanup.callback(logger.close)
        trainer_object.initialize(agent_object, environment_object, test_environment_object, logger, run_path)
        if state is not None:
            try:
                trainer_object.load(state)
            except checkpoint.CheckpointError as error:
                raise UserError(str(error)) from None
            except (KeyError, RuntimeError, ValueError) as error:
                raise UserError(f"checkpoint {checkpoint_file} does not fit this agent and env: "
                                f"{_describe(error)}") from None
            Logger.log(f"Resuming {run_path} from {checkpoint_file}")
            _record_resume(run_path, checkpoint_file, command)

        scope.update(agent=agent_object, environment=environment_object, test_environment=test_environment_object,
                     trainer=trainer_object, logger=logger)
        execute("before_training", before_training, scope)
        trainer_object.run()
        execute("after_training", after_training, scope)
    return run_path


def _record_resume(run_path, checkpoint_file, command):
    from tonic_trl.files import atomic_write_text
    config_file = os.path.join(run_path, "config.yaml")
    with open(config_file) as file:
        config = yaml.safe_load(file) or {}
    config.setdefault("resumes", []).append({"checkpoint": checkpoint_file,
                                             "command": command or " ".join(sys.argv)})
    atomic_write_text(config_file, yaml.safe_dump(config, sort_keys=True))


def parser():
    parser = argparse.ArgumentParser(prog="python -m tonic_trl.train", description=__doc__.splitlines()[0])
    parser.add_argument("--header")
    parser.add_argument("--agent")
    parser.add_argument("--environment", "--env")
    parser.add_argument("--test_environment", "--test_env")
    parser.add_argument("--trainer")
    parser.add_argument("--before_training")
    parser.add_argument("--after_training")
    parser.add_argument("--parallel", type=int, default=1)
    parser.add_argument("--sequential", type=int, default=1)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--name")
    parser.add_argument("--environment_name")
    parser.add_argument("--checkpoint", default="last")
    parser.add_argument("--path")
    parser.add_argument("--wandb", action="store_true", help="also log to Weights & Biases")
    return parser


def main(argv=None):
    args = vars(parser().parse_args(argv))
    args["checkpoint_name"] = args.pop("checkpoint")
    from tonic_trl.trainer import TrainingError
    try:
        train(**args, command=" ".join([sys.executable, "-m", "tonic_trl.train", *(argv or sys.argv[1:])]))
    except (UserError, TrainingError, ImportError) as error:
        print(f"Error: {error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("Interrupted: resume with --path and the last checkpoint", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
