"""Launching a training run: from `train.settle`'s Settings, the steps that build the envs, the
agent and the trainer, open the run folder (its lock, config.yaml, logger and checkpoint) and
train. It loads torch and TorchRL: `train` imports it once the flags are checked."""

import contextlib
import os
import sys

from tonic_trl import checkpoint, devices, models, seeding
from tonic_trl.agents import ActionSpecError, Agent
from tonic_trl.cli import UserError, describe, evaluate, execute, make_environment, namespace
from tonic_trl.envs import distribute
from tonic_trl.envs.control_suite import RUN_PATH_VARIABLE
from tonic_trl.logger import Logger, WandbError
from tonic_trl.run_folder import (check_new_run_folder, first_usable, last_epoch_step, record_resume,
                                  remove_half_written, run_lock, versions)
from tonic_trl.threads import ThreadsError, configure


def run(settings):
    """Builds what `settings` names, trains it and returns the run folder."""
    device, threads_used = _configure_process(settings)
    scope = namespace()
    with contextlib.ExitStack() as cleanup:  # the lock, envs, worker processes and wandb close on any exit
        if settings.resume_path is not None:  # before anything reads the run: no other process trains it
            cleanup.enter_context(run_lock(settings.resume_path))
            remove_half_written(settings.resume_path)
        execute("header", settings.header, scope)
        environment, test_environment, agent, trainer = _build(settings, scope, device, cleanup)
        run_path = _enter_run_folder(settings, agent, test_environment, cleanup)
        _seed_and_initialize(settings, environment, test_environment, agent)
        if settings.resume_path is None:
            settings.config = _new_config(settings, agent, threads_used)
        checkpoint_file, state = None, None
        if settings.candidates:
            workers = max(environment.batch_size.numel(), 1)
            checkpoint_file, state = first_usable(settings.candidates, agent, workers)
        logger = _open_logger(settings, run_path, state, cleanup)
        try:
            trainer.initialize(agent, environment, test_environment, logger, run_path)
        except ValueError as error:  # the --trainer expression's device is not the agent's
            raise UserError(str(error)) from None
        if state is not None:
            _resume(settings, trainer, run_path, checkpoint_file, state)
        scope.update(agent=agent, environment=environment, test_environment=test_environment,
                     trainer=trainer, logger=logger)
        execute("before_training", settings.before_training, scope)
        trainer.run()
        execute("after_training", settings.after_training, scope)
    return run_path


def _configure_process(settings):
    """The device to train on (None: the agent's own) and the trainer's CPU threads, set before
    the header and anything else runs torch."""
    try:
        device = None if settings.device is None else devices.resolve(settings.device)
    except devices.DeviceError as error:
        raise UserError(f"--device: {error}") from None
    if device is not None and device.type not in ("cpu", "cuda", "mps"):
        raise UserError(f"--device {device}: not a device to train on (cpu, cuda, cuda:<index> or auto)")
    try:
        threads_used = configure(settings.threads, workers=int(settings.parallel), device=device)
    except ThreadsError as error:
        raise UserError(str(error)) from None
    return device, threads_used


def _build(settings, scope, device, cleanup):
    """The training envs (distributed over the workers), the test env, the agent and the trainer,
    from their expressions; the envs close with `cleanup`."""
    environment = distribute(lambda: make_environment("environment", settings.environment, scope),
                             settings.parallel, settings.sequential)
    cleanup.callback(environment.close)
    test_environment = make_environment("test_environment", settings.test_environment, scope)
    cleanup.callback(test_environment.close)
    agent = evaluate("agent", settings.agent, scope)
    if not isinstance(agent, Agent):
        raise UserError(f"--agent {settings.agent!r} gave a {type(agent).__name__}, not a tonic_trl agent")
    trainer = evaluate("trainer", settings.trainer, scope)
    if device is not None:
        agent.device = trainer.device = device
    try:  # a device named in the --agent expression, before anything is written
        agent.device = devices.resolve(getattr(agent, "device", None))
    except devices.DeviceError as error:
        raise UserError(f"--agent {settings.agent!r}: {error}") from None
    return environment, test_environment, agent, trainer


def _enter_run_folder(settings, agent, test_environment, cleanup):
    """Names the run (completing `settings`), locks its folder and points the envs at it."""
    layout = settings.parallel != 1 or settings.sequential != 1
    settings.name = settings.name or agent.name + (f"-{settings.parallel}x{settings.sequential}" if layout else "")
    settings.environment_name = settings.environment_name or getattr(test_environment, "name", None) \
        or type(test_environment).__name__
    run_path = settings.resume_path or settings.restart_path or \
        os.path.join(settings.environment_name, settings.name, str(settings.seed))
    if settings.resume_path is None:
        cleanup.enter_context(run_lock(run_path))
        check_new_run_folder(run_path, settings.restart)
    os.environ[RUN_PATH_VARIABLE] = os.path.abspath(run_path)
    return run_path


def _seed_and_initialize(settings, environment, test_environment, agent):
    seeding.seed_globals(settings.seed)
    environment.set_seed(settings.seed)
    test_environment.set_seed(seeding.test_env_seed(settings.seed))
    try:
        agent.initialize(environment.observation_spec, environment.action_spec,
                         seed=seeding.agent_seed(settings.seed))
    except (ActionSpecError, models.ObservationSpecError) as error:
        raise UserError(f"--agent {settings.agent!r}: {error}") from None


def _new_config(settings, agent, threads_used):
    """A new run's config.yaml: the flags as given, and as resolved (with the versions)."""
    return {**settings.recorded, "resolved": {
        "agent": settings.agent, "environment": settings.environment,
        "test_environment": settings.test_environment, "trainer": settings.trainer, "header": settings.header,
        "name": settings.name, "environment_name": settings.environment_name, "seed": settings.seed,
        "parallel": settings.parallel, "sequential": settings.sequential, "device": str(agent.device),
        "threads": threads_used, "command": settings.command or " ".join(sys.argv), "versions": versions()}}


def _open_logger(settings, run_path, state, cleanup):
    wandb_settings = None
    if settings.wandb_mode is not None:
        group = f"{settings.environment_name}/{settings.name}"
        wandb_settings = {"mode": None if settings.wandb_mode == "default" else settings.wandb_mode,
                          "config": settings.config, "name": f"{group}/{settings.seed}", "group": group,
                          **{key: value for key, value in settings.wandb_flags.items() if value is not None}}
    resume = settings.resume_path is not None
    try:
        logger = Logger(run_path, config=None if resume else settings.config, resume=resume,
                        resume_step=None if state is None else last_epoch_step(state["trainer"]),
                        wandb=wandb_settings)
    except FileExistsError:  # (with checkpoints, check_new_run_folder refused it before)
        raise UserError(f"{run_path} already holds a run, stopped before its first checkpoint: restart it "
                        "from step 0 with --restart, or pick another --name or --seed") from None
    except WandbError as error:
        raise UserError(str(error)) from None
    cleanup.callback(logger.close)
    return logger


def _resume(settings, trainer, run_path, checkpoint_file, state):
    """Loads the checkpoint's state into the trainer and records the resume in config.yaml."""
    try:
        inexact = trainer.load(state, exact=not settings.inexact_resume)
    except checkpoint.CheckpointError as error:
        raise UserError(str(error)) from None
    except (KeyError, RuntimeError, ValueError) as error:
        raise UserError(f"checkpoint {checkpoint_file} does not fit this agent and env: "
                        f"{describe(error)}") from None
    Logger.log(f"Resuming {run_path} from {checkpoint_file}")
    if inexact is not None:
        Logger.warning(f"an inexact resume (--inexact-resume): {inexact}; the envs start new episodes")
    record_resume(run_path, checkpoint_file, settings.command, str(trainer.device), inexact)
