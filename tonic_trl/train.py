"""Trains an agent: `python -m tonic_trl.train --agent ... --environment ...`.

As in Tonic, `--agent`, `--environment`, `--test_environment` and `--trainer` are
Python expressions evaluated after the `--header` code, in a namespace where
`tonic_trl` is imported; the strings are recorded in config.yaml. The run goes to
ENVIRONMENT_NAME/NAME/SEED under the current folder. `--path RUN` resumes a run
exactly from its last checkpoint (or `--checkpoint N`), continuing its step counter
and appending to its log.csv.

example:
  python -m tonic_trl.train --agent "tonic_trl.agents.TD3()" \\
      --environment "tonic_trl.envs.Gym('Pendulum-v1')" --seed 0
"""

import dataclasses
import inspect
import os
import sys

from tonic_trl.cli import Parser, UserError, read_config, report
# Re-exported: these were train's before they were shared (benchmark/sweep.py imports them from here).
from tonic_trl.cli import evaluate, execute, make_environment, namespace  # noqa: F401
from tonic_trl.run_folder import run_lock  # noqa: F401

WANDB_MODES = ("online", "offline", "off")
PARENT_VARIABLE = "TONIC_TRL_DIE_WITH_PARENT"  # a pid: set by benchmark/sweep.py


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
    from its recorded config. Returns the run folder."""
    from tonic_trl.launch import run
    return run(settle(dict(locals())))


# The flags config.yaml records as given (with `checkpoint`, and `restart` when set).
RECORDED_FLAGS = ("header", "agent", "environment", "test_environment", "trainer", "before_training",
                  "after_training", "parallel", "sequential", "seed", "name", "environment_name", "path",
                  "device", "threads")


@dataclasses.dataclass
class Settings:
    """A train call's flags (train's parameters of the same names), completed from a `--path`
    run's config.yaml and checked by `settle`."""
    recorded: dict  # the flags as given, for config.yaml
    wandb_flags: dict  # W&B's project, entity and group
    header: str = None
    agent: str = None
    environment: str = None
    test_environment: str = None
    trainer: str = None
    before_training: str = None
    after_training: str = None
    parallel: int = 1
    sequential: int = 1
    seed: int = 0
    name: str = None
    environment_name: str = None
    checkpoint_name: str = "last"
    device: str = None
    threads: int = None
    inexact_resume: bool = False
    restart: bool = False
    command: str = None
    wandb_mode: str = None  # as _wandb_mode gives it
    resume_path: str = None  # the run folder this call continues
    restart_path: str = None  # the run folder this call starts again from step 0
    candidates: list = dataclasses.field(default_factory=list)  # the checkpoints to resume from, newest first
    config: dict = None  # the --path run's config.yaml (a new run's, once launched)


def settle(flags):
    """The Settings of a train call from its flags (all of train's parameters). Only reads files
    and checks values: bad flags are refused before torch or TorchRL loads."""
    from tonic_trl.threads import ThreadsError, parse
    checkpoint_name, path, restart = flags["checkpoint_name"], flags["path"], flags["restart"]
    recorded = {**{key: flags[key] for key in RECORDED_FLAGS}, "checkpoint": checkpoint_name,
                **({"restart": True} if restart else {})}
    fields = {field.name for field in dataclasses.fields(Settings)}
    wandb_flags = {key: flags[f"wandb_{key}"] for key in ("project", "entity", "group")}
    settings = Settings(recorded, wandb_flags, **{key: value for key, value in flags.items() if key in fields})
    if restart and checkpoint_name != "last":
        raise UserError(f"--restart starts from step 0: drop --checkpoint {checkpoint_name}")
    if path is not None:
        _from_run_folder(settings, path, checkpoint_name)
    if settings.inexact_resume and settings.resume_path is None:
        raise UserError("--inexact-resume is for a resume: pass it with --path RUN")
    if settings.agent is None:
        raise UserError("no agent: pass --agent, e.g. --agent 'tonic_trl.agents.UniformRandom()'")
    if settings.environment is None:
        raise UserError("no environment: pass --environment, e.g. --environment 'tonic_trl.envs.Gym(\"Pendulum-v1\")'")
    settings.test_environment = settings.test_environment or settings.environment
    settings.trainer = settings.trainer or "tonic_trl.Trainer()"
    if int(settings.parallel) < 1 or int(settings.sequential) < 1:
        raise UserError(f"--parallel and --sequential must be at least 1, not {settings.parallel} "
                        f"and {settings.sequential}")
    try:
        settings.recorded["threads"] = settings.threads = parse(settings.threads)
    except ThreadsError as error:
        raise UserError(str(error)) from None
    settings.wandb_mode = _wandb_mode(flags["wandb"], settings.resume_path)
    if settings.wandb_mode is None and any(value is not None for value in settings.wandb_flags.values()):
        used = next(flag for flag, value in settings.wandb_flags.items() if value is not None)
        raise UserError(f"--wandb_{used} is for W&B runs: add --wandb (or --wandb offline)")
    if settings.wandb_mode is not None:
        _check_wandb_installed()
    return settings


def _from_run_folder(settings, path, checkpoint_name):
    """Completes `settings` from the run at `path`: a resume (its checkpoints), a restart, or a
    new run from its recorded expressions (`--checkpoint none`, or a new --agent)."""
    config_file = os.path.join(path, "config.yaml")
    if not os.path.isfile(config_file):
        raise UserError(f"--path {path} has no config.yaml: not a tonic_trl run folder")
    settings.config = read_config(config_file)
    if settings.restart:
        settings.restart_path = path
    elif settings.agent is None and checkpoint_name != "none":
        from tonic_trl import checkpoint
        if checkpoint_name == "last" and not checkpoint.available_steps(path):
            raise UserError(f"{path} has no checkpoint to resume from (it stopped before its first one): "
                            f"restart it from step 0 with --path {path} --restart")
        try:
            settings.candidates = checkpoint.candidates_for(path, checkpoint_name)
        except checkpoint.CheckpointError as error:
            raise UserError(str(error)) from None
        settings.resume_path = path
    resolved = settings.config.get("resolved", settings.config)
    for key in ("header", "agent", "trainer", "test_environment", "environment"):
        setattr(settings, key, getattr(settings, key) or resolved.get(key))
    if settings.resume_path is not None or settings.restart_path is not None:  # the same run, continued or again
        for key in ("parallel", "sequential", "seed", "name", "environment_name"):
            setattr(settings, key, resolved.get(key, getattr(settings, key)))
        settings.device = settings.device or resolved.get("device")
        # The count the run used (the rule's choice depends on the load at its start).
        settings.threads = (settings.threads if settings.threads is not None
                            else settings.config.get("threads") or resolved.get("threads"))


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


def parser():
    parser = Parser("python -m tonic_trl.train", __doc__)
    add = parser.add_argument
    add("--header", help="Python code run first, in the namespace of the expressions below (tonic_trl, "
        "torchrl, agents and envs are imported there), e.g. --header \"import gymnasium_robotics\"")
    add("--agent", help="the agent, a Python expression (default on a resume: the run's), "
        "e.g. --agent \"tonic_trl.agents.TD3()\"")
    add("--environment", "--env", help="the training env, a Python expression giving a TorchRL env "
        "(default on a resume: the run's), e.g. --environment \"tonic_trl.envs.Gym('Pendulum-v1')\"")
    add("--test_environment", "--test_env", help="the env of the test episodes (default: --environment's "
        "expression again), e.g. --test_environment \"tonic_trl.envs.Gym('Pendulum-v1')\"")
    add("--trainer", help="the trainer, a Python expression (default tonic_trl.Trainer()), "
        "e.g. --trainer \"tonic_trl.Trainer(steps=int(1e5), epoch_steps=5000, save_steps=int(5e4))\"")
    add("--before_training", help="Python code run before training, with agent, environment, "
        "test_environment, trainer and logger defined, e.g. --before_training \"print(agent)\"")
    add("--after_training", help="Python code run after training, as --before_training, "
        "e.g. --after_training \"print(trainer.steps)\"")
    add("--parallel", type=int, default=1, help="env worker processes (default 1), e.g. --parallel 4")
    add("--sequential", type=int, default=1, help="envs stepped one after the other in each worker "
        "(default 1), e.g. --sequential 8")
    add("--seed", type=int, default=0, help="the run's seed, the last folder of its path (default 0), e.g. --seed 3")
    add("--name", help="the run's agent folder (default: the agent's name, with -PxS for --parallel P "
        "--sequential S), e.g. --name TD3-small")
    add("--environment_name", help="the run's environment folder (default: the test env's name), "
        "e.g. --environment_name Pendulum")
    add("--checkpoint", default="last", help="with --path: the checkpoint to resume from, 'last' (default) or "
        "a step; 'none' starts a new run from the run's expressions, e.g. --checkpoint 100000")
    add("--path", help="a run folder to resume (its config.yaml names the agent, envs and trainer), "
        "e.g. --path Pendulum-v1/TD3/0")
    add("--restart", action="store_true",
        help="start a run folder that has no checkpoint (stopped before its first one) again "
             "from step 0, in place: with --path RUN, from its config.yaml; else with this "
             "command's flags, e.g. --path Pendulum-v1/TD3/0 --restart")
    add("--verbose", action="store_true", help="also print the libraries' INFO lines (TorchRL's storage line, "
        "simulators' banners), e.g. --verbose")
    add("--inexact-resume", "--inexact_resume", dest="inexact_resume", action="store_true",
        help="resume a run whose checkpoint lacks the envs' state (an env that can't give "
             "it): the envs start new episodes, so the run continues but not exactly, "
             "e.g. --path Pendulum-v1/TD3/0 --inexact-resume")
    add("--device", help="where the agent trains: cpu, cuda, cuda:N or auto (CUDA when available); default: "
        "the run's recorded device on a resume, else the agent's own, else cpu. The envs stay on the CPU, "
        "e.g. --device cuda:0")
    add("--threads", help="torch's CPU threads in the trainer, at most the cores this process may use; "
        "default: the run's recorded --threads on a resume, else 1 (tonic_trl/threads.py says why); "
        "env workers use 1 each, e.g. --threads 2")
    add("--wandb", nargs="?", const=True, choices=WANDB_MODES,
        help="also log to Weights & Biases: online, offline (no network; `wandb sync` later) or off; "
             "without a value, WANDB_MODE's or online. A resume continues the run's W&B run, "
             "e.g. --wandb offline")
    add("--wandb_project", help="W&B project (default: W&B's own, or WANDB_PROJECT), e.g. --wandb_project tonic")
    add("--wandb_entity", help="W&B entity, a user or team (default: W&B's own), e.g. --wandb_entity my-team")
    add("--wandb_group", help="W&B group (default: <environment_name>/<name>, a run's seeds), "
        "e.g. --wandb_group td3-sweep")
    return parser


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
    verbose = args.pop("verbose")
    command = " ".join([sys.executable, "-m", "tonic_trl.train", *(argv or sys.argv[1:])])
    flags = inspect.signature(train).bind(**args, command=command)
    flags.apply_defaults()
    try:
        settings = settle(flags.arguments)  # a bad flag is refused here, before torch loads
    except (UserError, ImportError) as error:
        report("Error", error)
        return 2
    from tonic_trl.launch import run  # loads torch and TorchRL
    from tonic_trl.logger import quiet_libraries
    from tonic_trl.trainer import Interrupted, TrainingError
    quiet_libraries(verbose)  # once TorchRL's import has made its logger, whose lines it reformats
    try:
        run(settings)
    except (UserError, TrainingError, ImportError) as error:
        report("Error", error)
        return 2
    except Interrupted as error:
        report("Interrupted", error)
        return 128 + error.signal_number
    except KeyboardInterrupt:
        report("Interrupted", "resume the run with --path RUN from its last checkpoint; one stopped before "
                              "its first checkpoint restarts with --restart")
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
