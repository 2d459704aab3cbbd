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
import importlib.metadata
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


SIMULATORS = ("mujoco", "dm-control", "pybullet")


def versions():
    import gymnasium
    import tensordict
    import torch
    import torchrl

    import tonic_trl
    found = {"python": platform.python_version(), "torch": str(torch.__version__),
             "torchrl": str(torchrl.__version__), "tensordict": str(tensordict.__version__),
             "gymnasium": str(gymnasium.__version__), "tonic_trl": tonic_trl.__version__}
    for simulator in SIMULATORS:  # a simulator's release can change every trajectory's last bits
        try:
            found[simulator] = importlib.metadata.version(simulator)
        except importlib.metadata.PackageNotFoundError:
            pass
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


WANDB_MODES = ("online", "offline", "off")


def train(header=None, agent=None, environment=None, test_environment=None, trainer=None,
          before_training=None, after_training=None, parallel=1, sequential=1, seed=0, name=None,
          environment_name=None, checkpoint_name="last", path=None, wandb=None, wandb_project=None,
          wandb_entity=None, wandb_group=None, command=None, device=None, restart=False, inexact_resume=False,
          threads=None):
    """Everything `python -m tonic_trl.train` does, callable from Python. `inexact_resume`
    lets a resume continue in new episodes where the checkpoint lacks the envs' state (which
    config.yaml's `resumes` then records). `device` ('cpu',
    'cuda', 'cuda:N', 'auto'; None: the run's recorded one on a resume, else the agent's own,
    else the CPU) is set on the agent and trainer, over any device in their expressions. `threads`
    (None: the run's recorded --threads on a resume, else `tonic_trl.threads`' rule) sets torch's
    CPU threads. `wandb` is
    'online', 'offline', True (WANDB_MODE's mode, else online), 'off' (or False), or None: off for a new run, and for a
    resume whatever the run used (its W&B run continues). `restart` starts a run folder that holds
    no checkpoint (a run stopped before its first one) again from step 0, in place: with `path`,
    from its recorded config."""
    arguments = dict(header=header, agent=agent, environment=environment, test_environment=test_environment,
                     trainer=trainer, before_training=before_training, after_training=after_training,
                     parallel=parallel, sequential=sequential, seed=seed, name=name,
                     environment_name=environment_name, checkpoint=checkpoint_name, path=path, device=device,
                     threads=threads, **({"restart": True} if restart else {}))
    candidates, resume_path, restart_path, config = [], None, None, None
    if restart and checkpoint_name != "last":
        raise UserError(f"--restart starts from step 0: drop --checkpoint {checkpoint_name}")
    if path is not None:
        config_file = os.path.join(path, "config.yaml")
        if not os.path.isfile(config_file):
            raise UserError(f"--path {path} has no config.yaml: not a tonic_trl run folder")
        config = read_config(config_file)
        if restart:
            restart_path = path
        elif agent is None and checkpoint_name != "none":
            if checkpoint_name == "last" and not checkpoint.available_steps(path):
                raise UserError(f"{path} has no checkpoint to resume from (it stopped before its first one): "
                                f"restart it from step 0 with --path {path} --restart")
            try:
                candidates = checkpoint.candidates_for(path, checkpoint_name)
            except checkpoint.CheckpointError as error:
                raise UserError(str(error)) from None
            resume_path = path
        resolved = config.get("resolved", config)
        header = header or resolved.get("header")
        agent = agent or resolved.get("agent")
        trainer = trainer or resolved.get("trainer")
        test_environment = test_environment or resolved.get("test_environment")
        environment = environment or resolved.get("environment")
        if resume_path is not None or restart_path is not None:  # the same run, continued or again
            parallel, sequential = resolved.get("parallel", parallel), resolved.get("sequential", sequential)
            seed, name = resolved.get("seed", seed), resolved.get("name", name)
            environment_name = resolved.get("environment_name", environment_name)
            device = device or resolved.get("device")
            # The count the run used (the rule's choice depends on the load at its start).
            threads = threads if threads is not None else config.get("threads") or resolved.get("threads")
    if inexact_resume and resume_path is None:
        raise UserError("--inexact-resume is for a resume: pass it with --path RUN")
    if agent is None:
        raise UserError("no agent: pass --agent, e.g. --agent 'tonic_trl.agents.UniformRandom()'")
    if environment is None:
        raise UserError("no environment: pass --environment, e.g. --environment 'tonic_trl.envs.Gym(\"Pendulum-v1\")'")
    test_environment = test_environment or environment
    trainer = trainer or "tonic_trl.Trainer()"
    if int(parallel) < 1 or int(sequential) < 1:
        raise UserError(f"--parallel and --sequential must be at least 1, not {parallel} and {sequential}")
    from tonic_trl import devices
    try:
        device = None if device is None else devices.resolve(device)  # before anything is built
    except devices.DeviceError as error:
        raise UserError(f"--device: {error}") from None
    if device is not None and device.type not in ("cpu", "cuda", "mps"):
        raise UserError(f"--device {device}: not a device to train on (cpu, cuda, cuda:<index> or auto)")
    from tonic_trl.threads import ThreadsError, configure, parse
    try:  # before the header and anything else runs torch
        arguments["threads"] = threads = parse(threads)
        threads_used = configure(threads, workers=int(parallel), device=device)
    except ThreadsError as error:
        raise UserError(str(error)) from None
    from tonic_trl.logger import Logger, WandbError
    wandb_mode = _wandb_mode(wandb, resume_path)
    wandb_flags = {"project": wandb_project, "entity": wandb_entity, "group": wandb_group}
    if wandb_mode is None and any(value is not None for value in wandb_flags.values()):
        used = next(flag for flag, value in wandb_flags.items() if value is not None)
        raise UserError(f"--wandb_{used} is for W&B runs: add --wandb (or --wandb offline)")
    if wandb_mode is not None:
        _check_wandb_installed()

    scope = namespace()
    with contextlib.ExitStack() as cleanup:  # the lock, envs, worker processes and wandb close on any exit
        if resume_path is not None:  # before anything reads the run: no other process trains it
            cleanup.enter_context(run_lock(resume_path))
            _remove_half_written(resume_path)
        execute("header", header, scope)
        from tonic_trl.envs import distribute
        environment_object = distribute(lambda: make_environment("environment", environment, scope),
                                        parallel, sequential)
        cleanup.callback(environment_object.close)
        test_environment_object = make_environment("test_environment", test_environment, scope)
        cleanup.callback(test_environment_object.close)
        agent_object = evaluate("agent", agent, scope)
        from tonic_trl.agents import ActionSpecError, Agent
        if not isinstance(agent_object, Agent):
            raise UserError(f"--agent {agent!r} gave a {type(agent_object).__name__}, not a tonic_trl agent")
        trainer_object = evaluate("trainer", trainer, scope)
        if device is not None:
            agent_object.device = trainer_object.device = device
        try:  # a device named in the --agent expression, before anything is written
            agent_object.device = devices.resolve(getattr(agent_object, "device", None))
        except devices.DeviceError as error:
            raise UserError(f"--agent {agent!r}: {error}") from None

        name = name or agent_object.name + (f"-{parallel}x{sequential}" if parallel != 1 or sequential != 1 else "")
        environment_name = environment_name or getattr(test_environment_object, "name", None) \
            or type(test_environment_object).__name__
        run_path = resume_path or restart_path or os.path.join(environment_name, name, str(seed))
        if resume_path is None:
            cleanup.enter_context(run_lock(run_path))
            _check_new_run_folder(run_path, restart)
        os.environ[RUN_PATH_VARIABLE] = os.path.abspath(run_path)

        seeding.seed_globals(seed)
        environment_object.set_seed(seed)
        test_environment_object.set_seed(seeding.test_env_seed(seed))
        try:
            agent_object.initialize(environment_object.observation_spec, environment_object.action_spec,
                                    seed=seeding.agent_seed(seed))
        except ActionSpecError as error:
            raise UserError(f"--agent {agent!r}: {error}") from None

        if resume_path is None:
            config = {**arguments, "resolved": {
                "agent": agent, "environment": environment, "test_environment": test_environment,
                "trainer": trainer, "header": header, "name": name, "environment_name": environment_name,
                "seed": seed, "parallel": parallel, "sequential": sequential,
                "device": str(agent_object.device), "threads": threads_used,
                "command": command or " ".join(sys.argv), "versions": versions()}}
        checkpoint_file, state = None, None
        if candidates:
            workers = max(environment_object.batch_size.numel(), 1)
            checkpoint_file, state = _first_usable(candidates, agent_object, workers)
        wandb_settings = None
        if wandb_mode is not None:
            wandb_settings = {"mode": None if wandb_mode == "default" else wandb_mode, "config": config, "name": f"{environment_name}/{name}/{seed}",
                              "group": f"{environment_name}/{name}",
                              **{key: value for key, value in wandb_flags.items() if value is not None}}
        try:
            logger = Logger(run_path, config=None if resume_path else config, resume=resume_path is not None,
                            resume_step=None if state is None else _last_epoch_step(state["trainer"]),
                            wandb=wandb_settings)
        except FileExistsError:  # (with checkpoints, _check_new_run_folder refused it before)
            raise UserError(f"{run_path} already holds a run, stopped before its first checkpoint: restart it "
                            "from step 0 with --restart, or pick another --name or --seed") from None
        except WandbError as error:
            raise UserError(str(error)) from None
        cleanup.callback(logger.close)
        try:
            trainer_object.initialize(agent_object, environment_object, test_environment_object, logger, run_path)
        except ValueError as error:  # the --trainer expression's device is not the agent's
            raise UserError(str(error)) from None
        if state is not None:
            try:
                inexact = trainer_object.load(state, exact=not inexact_resume)
            except checkpoint.CheckpointError as error:
                raise UserError(str(error)) from None
            except (KeyError, RuntimeError, ValueError) as error:
                raise UserError(f"checkpoint {checkpoint_file} does not fit this agent and env: "
                                f"{_describe(error)}") from None
            Logger.log(f"Resuming {run_path} from {checkpoint_file}")
            if inexact is not None:
                Logger.warning(f"an inexact resume (--inexact-resume): {inexact}; the envs start new episodes")
            _record_resume(run_path, checkpoint_file, command, str(trainer_object.device), inexact)

        scope.update(agent=agent_object, environment=environment_object, test_environment=test_environment_object,
                     trainer=trainer_object, logger=logger)
        execute("before_training", before_training, scope)
        trainer_object.run()
        execute("after_training", after_training, scope)
    return run_path


def _check_new_run_folder(run_path, restart):
    """Refuses a new run in a folder holding a run with checkpoints (the way on is --path);
    with `restart`, clears the files of a run that has none, so that it starts again."""
    steps = checkpoint.available_steps(run_path)
    if steps:
        raise UserError(f"{run_path} already holds a run (checkpoints up to step {steps[-1]}): resume it with "
                        f"--path {run_path}, or pick another --name or --seed")
    if restart:
        from tonic_trl.logger import WANDB_RUN_FILE
        for name in ("log.csv", WANDB_RUN_FILE):  # a new W&B run too: the old one's steps are past
            with contextlib.suppress(FileNotFoundError):
                os.remove(os.path.join(run_path, name))


def _last_epoch_step(trainer_state):
    """The step of the last epoch a checkpoint's run logged: log rows after it are written again
    by the resume (a final partial epoch's row included, when the resume goes on past it)."""
    return trainer_state["steps"] - trainer_state.get("steps_in_epoch", 0)


def read_config(config_file):
    """A run's config.yaml as a dict; a file edited into invalid YAML is a UserError naming it."""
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


def _first_usable(candidates, agent, workers):
    """The first checkpoint among `candidates` (newest first) that loads into this agent and
    env layout; each one skipped gets a one-line warning naming it and why."""
    from tonic_trl.logger import Logger
    problems = []
    for index, file in enumerate(candidates):
        try:
            state = checkpoint.load(file, agent_class=type(agent).__name__)
            saved = state.get("trainer", {}).get("scores")
            if saved is not None and len(saved) != workers:
                raise checkpoint.CheckpointError(f"checkpoint {file} has {len(saved)} workers, this run {workers}")
            try:  # a trial: run() loads it again, after the collector's first policy call
                agent.load_state_dict(state["agent"])
            except (KeyError, RuntimeError, ValueError, TypeError, IndexError) as error:
                raise checkpoint.CheckpointError(f"checkpoint {file} does not fit this agent: "
                                                 f"{_describe(error)}") from None
        except checkpoint.CheckpointError as error:
            problems.append(str(error))
            if index + 1 < len(candidates):
                Logger.warning(f"{error}; falling back to the checkpoint before it, {candidates[index + 1]}")
            continue
        return file, state
    if len(problems) == 1:
        raise UserError(problems[0])
    raise UserError(f"no usable checkpoint in {os.path.dirname(candidates[0])}: {problems[0]} "
                    f"(and the {len(problems) - 1} older one(s) as well)")


def _remove_half_written(run_path):
    from tonic_trl.logger import Logger
    for file in checkpoint.half_written(run_path):
        os.remove(file)
        Logger.warning(f"removed {file}, a checkpoint whose writing was interrupted (the run was killed "
                       "while saving it)")


@contextlib.contextmanager
def run_lock(run_path):
    """Holds an exclusive lock on the run folder (its `.lock` file) while a process trains
    it; a second process is refused with one line. The OS drops the lock when the holder
    dies, even on kill -9, so a stale lock never blocks a resume."""
    try:
        import fcntl
    except ImportError:  # no fcntl (Windows): no lock
        yield
        return
    os.makedirs(run_path, exist_ok=True)
    lock_file = os.path.join(run_path, ".lock")
    with open(lock_file, "a+") as file:
        try:
            fcntl.flock(file, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            file.seek(0)
            holder = file.read().strip()
            raise UserError(f"{run_path} is being trained by another process{f' ({holder})' if holder else ''}: "
                            "wait for it to end or stop it") from None
        file.seek(0)
        file.truncate()
        file.write(f"process {os.getpid()} on {platform.node()}\n")
        file.flush()
        try:
            yield
        finally:
            file.truncate(0)
            fcntl.flock(file, fcntl.LOCK_UN)


def _wandb_mode(wandb, resume_path):
    """'online', 'offline', 'default' (WANDB_MODE's, else online) or None (no W&B)."""
    if wandb is True:
        return "default"
    if wandb is None and resume_path is not None:
        from tonic_trl.logger import WandbError, stored_wandb_run
        try:
            stored = stored_wandb_run(resume_path)
        except WandbError as error:
            raise UserError(str(error)) from None
        return None if stored is None else stored.get("mode", "online")
    if wandb in (None, False, "off"):
        return None
    if wandb not in WANDB_MODES:
        raise UserError(f"--wandb {wandb!r}: choose online, offline or off")
    return wandb


def _check_wandb_installed():
    try:
        import wandb  # noqa: F401
    except ImportError:
        raise UserError("--wandb needs the wandb package, which is not installed: "
                        "pip install -e '.[wandb]' (or pip install wandb)") from None


def _record_resume(run_path, checkpoint_file, command, device, inexact=None):
    """Appends this resume to config.yaml's `resumes`; an inexact one with `inexact_resume`: why."""
    from tonic_trl.files import atomic_write_text
    config_file = os.path.join(run_path, "config.yaml")
    config = read_config(config_file)
    resume = {"checkpoint": checkpoint_file, "device": device, "command": command or " ".join(sys.argv)}
    if inexact is not None:
        resume["inexact_resume"] = inexact
    config.setdefault("resumes", []).append(resume)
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
    parser.add_argument("--restart", action="store_true",
                        help="start a run folder that has no checkpoint (stopped before its first one) again "
                             "from step 0, in place: with --path RUN, from its config.yaml; else with this "
                             "command's flags, e.g. --path Pendulum-v1/TD3/0 --restart")
    parser.add_argument("--verbose", action="store_true",
                        help="also print the libraries' INFO lines (TorchRL's storage line, simulators' banners)")
    parser.add_argument("--inexact-resume", "--inexact_resume", dest="inexact_resume", action="store_true",
                        help="resume a run whose checkpoint lacks the envs' state (an env that can't give "
                             "it): the envs start new episodes, so the run continues but not exactly")
    parser.add_argument("--device", help="where the agent trains: cpu, cuda, cuda:N or auto (CUDA when "
                                         "available); default: the run's recorded device on a resume, else "
                                         "the agent's own, else cpu. The envs stay on the CPU")
    parser.add_argument("--threads", help="torch's CPU threads in the trainer, at most the cores this process "
                                          "may use; default: the run's recorded --threads on a resume, else 1 "
                                          "(tonic_trl/threads.py says why); env workers use 1 each")
    parser.add_argument("--wandb", nargs="?", const=True, choices=WANDB_MODES,
                        help="also log to Weights & Biases: online, offline (no network; `wandb sync` "
                             "later) or off; without a value, WANDB_MODE's or online. A resume continues "
                             "the run's W&B run")
    parser.add_argument("--wandb_project", help="W&B project (default: W&B's own, or WANDB_PROJECT)")
    parser.add_argument("--wandb_entity", help="W&B entity, a user or team (default: W&B's own)")
    parser.add_argument("--wandb_group", help="W&B group (default: <environment_name>/<name>, a run's seeds)")
    return parser


PARENT_VARIABLE = "TONIC_TRL_DIE_WITH_PARENT"  # a pid: set by benchmark/sweep.py


def _die_with_parent():
    """With PARENT_VARIABLE set, this process gets SIGKILL when its parent dies (Linux), as a
    sweep's run does when its Ray worker is lost: no orphan keeps training the run folder."""
    parent = os.environ.pop(PARENT_VARIABLE, None)
    if parent is None or not sys.platform.startswith("linux"):
        return
    import ctypes
    import signal
    try:
        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        return
    if os.getppid() != int(parent):  # it died before prctl
        os._exit(1)


def main(argv=None):
    _die_with_parent()
    args = vars(parser().parse_args(argv))
    args["checkpoint_name"] = args.pop("checkpoint")
    from tonic_trl.logger import quiet_libraries
    quiet_libraries(args.pop("verbose"))
    from tonic_trl.trainer import Interrupted, TrainingError
    try:
        train(**args, command=" ".join([sys.executable, "-m", "tonic_trl.train", *(argv or sys.argv[1:])]))
    except (UserError, TrainingError, ImportError) as error:
        print(f"Error: {error}", file=sys.stderr)
        return 2
    except Interrupted as error:
        print(f"Interrupted: {error}", file=sys.stderr)
        return 128 + error.signal_number
    except KeyboardInterrupt:
        print("Interrupted: resume the run with --path RUN from its last checkpoint; one stopped before its "
              "first checkpoint restarts with --restart", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
