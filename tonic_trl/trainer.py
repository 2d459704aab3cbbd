"""The training loop: a synchronous TorchRL collector, Tonic's epochs, tests, logs and checkpoints.

This file is over 400 lines because its checkpoint, signal and resume code reads and restores the
loop's own counters (steps, epochs, episode scores, the test env's state) at the loop's edges; the
env-state helpers it calls live in `envs.state`."""

import os
import signal
import threading
import time

import numpy as np
import torch
from tensordict.nn import TensorDictModuleBase
from torchrl.collectors import Collector
from torchrl.envs.utils import ExplorationType, set_exploration_type

from tonic_trl import checkpoint, devices, fast, seeding, threads
from tonic_trl.fast import calls as fast_calls, update as fast_update
from tonic_trl.envs import state as env_states
from tonic_trl.logger import Logger


class TrainingError(Exception):
    """Training stopped on bad numbers (NaN actions or losses); a last checkpoint was saved."""


class Interrupted(KeyboardInterrupt):
    """Training stopped on SIGINT or SIGTERM, after a checkpoint of where it was (`checkpoint`)."""

    def __init__(self, signal_number, checkpoint_file, run_path, steps):
        self.signal_number, self.checkpoint, self.run_path, self.steps = signal_number, checkpoint_file, run_path, steps
        super().__init__(f"stopped by {signal.Signals(signal_number).name} at step {steps}, saved in "
                         f"{checkpoint_file}: resume with --path {run_path}")


INTERRUPTING = (signal.SIGINT, signal.SIGTERM)

STEPS_CAP_VARIABLE = "TONIC_TRL_MAX_STEPS"


def steps_cap():
    """The environment's cap on every run, for quick checks (the README's test): with
    TONIC_TRL_MAX_STEPS=N each `run()` trains at most N steps (up to the batch boundary at or
    past them), with epochs and checkpoints at least every N steps. None when it is unset."""
    text = os.environ.get(STEPS_CAP_VARIABLE, "").strip()
    if not text:
        return None
    if not text.isdigit() or int(text) < 1:
        raise ValueError(f"{STEPS_CAP_VARIABLE}={text!r}: give a positive number of steps, or unset it")
    return int(text)


class _FiniteActions(TensorDictModuleBase):
    """Runs a policy and refuses non-finite actions before the env steps with them (an env
    fed NaN actions fails on its NaN observation instead, which hides the cause)."""

    def __init__(self, policy, key):
        super().__init__()
        self.policy, self.key = policy, key
        self.in_keys, self.out_keys = list(policy.in_keys), list(policy.out_keys)
        self.active = True

    def forward(self, tensordict):
        return self._act(tensordict, self.policy)

    def rollout_call(self):
        """A function equivalent to calling this module, for one rollout (what the fast layer's
        collector calls instead, see `fast.collector`): the fast layer's acting call of the
        policy, then the check; this module itself without the layer's calls."""
        return fast_calls.acting_call(self) if fast.uses("calls") else self

    def _act(self, tensordict, policy):
        return self._checked(policy(tensordict))

    def _checked(self, tensordict):
        if self.active and not _all_finite(tensordict.get("action")):
            raise FloatingPointError(f"non-finite value in '{self.key}'")
        return tensordict


fast_calls.WRAPPERS.add(_FiniteActions.forward)  # its acting call is the policy's, then the check


def _all_finite(tensor):
    """torch.isfinite(tensor).all(), in numpy (the action goes to the env's numpy core anyway)."""
    return bool(np.isfinite(tensor.numpy(force=True)).all())


class Trainer:
    """Tonic's Trainer (v0.3 defaults and meaning), driving any `tonic_trl.agents.Agent`.

    Steps count env steps summed over workers. Every `epoch_steps`, `test_episodes`
    episodes run on the test env with the test policy and one log row is written;
    every `save_steps` (and at the end) a checkpoint holds everything needed to
    continue exactly. The collector gathers `agent.steps_between_updates` steps per
    worker with fixed weights, then `agent.update` runs; so epochs and checkpoints
    fall on the first batch boundary at or past their step count. With `final_epoch` (the
    default), a run whose last batch ends inside an epoch logs that partial epoch too, after
    its last checkpoint, so that its last row is at its last step (Tonic's last row is at
    `steps`, which its epochs divide; ours end on whole batches, e.g. PPO's 4,096-step
    segments). A resume that extends the run drops that row and goes on with the epoch.

    SIGINT (Ctrl+C) or SIGTERM during `run()` stops training at the end of the current batch,
    where a checkpoint holds a consistent state (the one a `save_steps` checkpoint there
    would hold), writes that checkpoint and raises `Interrupted`: `--path` resumes the run
    exactly. A second signal stops at once, without it.

    Hooks extend the loop without editing it: `register_hook(point, fn)` with point
    in HOOK_POINTS. A hook is called as `fn(trainer, **data)`; a dict it returns is
    logged in the current epoch, and `trainer.stop()` ends training after this batch.

    The envs run on the CPU and the agent on its device (`device`: None takes the agent's;
    one given must be the agent's): the collector runs the policy there and sends each
    step's action back, stores the batch on the CPU (the trainer's counts and logs read
    it there) and the batch crosses to the device once, for `agent.update`. The one host
    read per batch is the check that the update's metrics are finite; the next batch's
    first action waits for the update anyway.
    """

    HOOK_POINTS = ("after_collect", "after_update", "epoch_end", "checkpoint")

    def __init__(self, steps=int(1e7), epoch_steps=int(2e4), save_steps=int(5e5), test_episodes=5,
                 show_progress=True, replace_checkpoint=False, device=None, final_epoch=True):
        self.device, self.final_epoch = device, final_epoch
        self.max_steps, self.epoch_steps, self.save_steps = int(steps), int(epoch_steps), int(save_steps)
        self.steps_cap, self._steps_asked = steps_cap(), self.max_steps
        if self.steps_cap is not None:  # a quick check still logs a row and writes a checkpoint
            self.max_steps = min(self.max_steps, self.steps_cap)
            self.epoch_steps = min(self.epoch_steps, self.steps_cap)
            self.save_steps = min(self.save_steps, self.steps_cap)
        self.test_episodes, self.show_progress = test_episodes, show_progress
        self.replace_checkpoint = replace_checkpoint
        self.hooks = {point: [] for point in self.HOOK_POINTS}
        self.steps = self.epochs = self.episodes = self.steps_in_epoch = self.steps_since_save = 0
        self.seconds = self.epoch_seconds = 0.0
        self.scores = self.lengths = None
        self._stop_requested = False
        self._interrupt = None  # the number of the signal that asked to stop, until run() stops
        self._resume_state = None

    def initialize(self, agent, environment, test_environment=None, logger=None, path=None):
        self.agent, self.environment, self.test_environment = agent, environment, test_environment
        agent_device = devices.resolve(getattr(agent, "device", None))
        if self.device is not None and devices.resolve(self.device) != agent_device:
            raise ValueError(f"the trainer's device is {devices.resolve(self.device)}, the agent's {agent_device}: "
                             "give the agent the same device (X(device=...))")
        self.device = agent_device
        self.logger, self.path = logger, path if path is not None else getattr(logger, "path", None)
        self.workers = max(environment.batch_size.numel(), 1)
        self.scores, self.lengths = np.zeros(self.workers), np.zeros(self.workers, np.int64)
        if test_environment is not None and self.test_episodes > 0 and \
                getattr(test_environment, "max_episode_steps", None) is None:
            Logger.warning(f"the test env has no step limit, so each of the {self.test_episodes} test episodes "
                           f"runs until the env ends it (at most {_episode_limit(test_environment):,} steps): "
                           "give it one (wrap(env, max_episode_steps=N)) or test with Trainer(test_episodes=0)")

    def register_hook(self, point, hook):
        if point not in self.hooks:
            raise ValueError(f"unknown hook point {point!r}; choose from {', '.join(self.HOOK_POINTS)}")
        self.hooks[point].append(hook)

    def stop(self):
        self._stop_requested = True

    def _call_hooks(self, point, **data):
        for hook in self.hooks[point]:
            metrics = hook(self, **data)
            for key, value in (metrics or {}).items():
                self._store(key, value)

    def _store(self, key, value, stats=False):
        if self.logger is not None:
            self.logger.store(key, value, stats)

    # The loop.
    def run(self):
        if self.steps_cap is not None:  # from where this run starts (a resume goes on N more steps)
            self.max_steps = min(self._steps_asked, self.steps + self.steps_cap)
            if self.max_steps < self._steps_asked:
                Logger.warning(f"{STEPS_CAP_VARIABLE}={self.steps_cap}: training stops at step {self.max_steps} "
                               f"of {self._steps_asked}")
        if self.steps >= self.max_steps:
            print(f"Nothing to do: {self.steps} steps done, the trainer's limit is {self.max_steps}")
            return
        resume = self._resume_state
        if resume is not None:  # the env continues its episodes when the collector resets it
            _set_env_state(self.environment, resume["env"], continue_episodes=True)
            _set_env_state(self.test_environment, resume["test_env"], continue_episodes=False)
        policy = _FiniteActions(self.agent.policy, "action")
        policy.active = False  # the collector's probe call on made-up inputs is not checked
        # Off the CPU the collector moves each step's TensorDict to the policy's device and the
        # action back; on the CPU nothing moves (naming the CPU devices would copy every step).
        cpu = torch.device("cpu")
        placement = {} if self.device == cpu else dict(
            policy_device=self.device, env_device=cpu, storing_device=cpu, trust_policy=True)
        collector = fast.lean(Collector)(
            self.environment, policy, frames_per_batch=self.agent.steps_between_updates * self.workers,
            total_frames=-1, exploration_type=ExplorationType.RANDOM, track_traj_ids=False,
            auto_register_policy_transforms=False, **placement)
        policy.active = True
        if resume is not None:  # after the collector's own policy call, which draws from the generators
            self._restore(resume)
            self._resume_state = None
        self._start = time.monotonic() - self.seconds
        self._epoch_start = time.monotonic() - self.epoch_seconds
        self._interrupt = None
        handlers = self._catch_signals()
        try:
            iterator = iter(collector)
            while True:
                try:
                    batch = next(iterator)
                except FloatingPointError as error:  # the env refused a non-finite action
                    self._fail(f"{error} during collection after step {self.steps}")
                self._record_collection(batch)
                self._call_hooks("after_collect", batch=batch)
                with fast_update.scope(self.agent):
                    metrics = self.agent.update(batch if self.device == cpu else batch.to(self.device), self.steps)
                self._record_metrics(metrics)
                self._call_hooks("after_update", metrics=metrics)
                self._update_clock()
                if self.show_progress and self.logger is not None:
                    self.logger.show_progress(self.steps, self.steps_in_epoch, self.epoch_steps, self.max_steps)
                if self.steps_in_epoch >= self.epoch_steps:
                    self._end_epoch()
                stop = self.steps >= self.max_steps or self._stop_requested
                saved = None
                if stop or self.steps_since_save >= self.save_steps:
                    saved = self.save()
                if stop:
                    if self.final_epoch and self.steps_in_epoch > 0:
                        self._end_epoch()  # after the checkpoint, which a longer resumed run goes on from
                    break
                if self._interrupt is not None:  # a batch boundary: the state a checkpoint here holds is whole
                    raise Interrupted(self._interrupt, saved or self._write_checkpoint(), self.path, self.steps)
        finally:
            self._restore_signals(handlers)
            collector.shutdown(close_env=False)

    def _catch_signals(self):
        """Turns SIGINT and SIGTERM into a request to stop at the end of the batch; returns
        the handlers they had. Only in the main thread (Python's rule) and with a run folder."""
        if self.path is None or threading.current_thread() is not threading.main_thread():
            return {}
        handlers = {number: signal.getsignal(number) for number in INTERRUPTING}

        def handler(number, frame):
            if self._interrupt is not None:  # the second one: stop now
                self._restore_signals(handlers)
                raise KeyboardInterrupt
            self._interrupt = number
            name = "Ctrl+C" if number == signal.SIGINT else signal.Signals(number).name
            # os.write, not print: the signal may arrive while the main code is printing.
            os.write(2, f"\n{name}: saving a checkpoint at the end of this batch, then stopping "
                        f"({name} again stops at once, without it)\n".encode())
        for number in INTERRUPTING:
            signal.signal(number, handler)
        return handlers

    @staticmethod
    def _restore_signals(handlers):
        for number, previous in handlers.items():
            signal.signal(number, previous if previous is not None else signal.SIG_DFL)

    def _record_collection(self, batch):
        steps = batch.numel()
        self.steps += steps
        self.steps_in_epoch += steps
        self.steps_since_save += steps
        if self.logger is not None:  # (the action statistics are the log's alone)
            actions = batch.get("action")  # finite: _FiniteActions checked each step's
            if actions.dim() == batch.dim():  # discrete actions: one index per step
                actions = actions[..., None]
            time_major = actions.reshape(self.workers, -1, actions.shape[-1]).transpose(0, 1)
            # One store per env step, as Tonic counts /size; float64 rows, which the logger keeps as they are.
            for step_actions in time_major.numpy().astype(np.float64):
                self._store("train/action", step_actions, stats=True)
        rewards = batch.get(("next", "reward")).reshape(self.workers, -1).numpy().astype(np.float64)
        dones = batch.get(("next", "done")).reshape(self.workers, -1).numpy()
        for worker in range(self.workers):
            self._record_episodes(worker, rewards[worker], dones[worker])

    def _record_episodes(self, worker, rewards, dones):
        start = 0
        for end in np.flatnonzero(dones):
            score = self.scores[worker] + rewards[start:end + 1].sum()
            self._store("train/episode_score", score, stats=True)
            self._store("train/episode_length", self.lengths[worker] + end + 1 - start, stats=True)
            self.scores[worker], self.lengths[worker] = 0.0, 0
            self.episodes += 1
            start = end + 1
        self.scores[worker] += rewards[start:].sum()
        self.lengths[worker] += len(rewards) - start

    def _record_metrics(self, metrics):
        """Stores the update's metrics, left on the device until the epoch's log row; one host
        read checks them all (a non-finite one stops training with its name)."""
        metrics = {key: torch.as_tensor(value, device=self.device) for key, value in (metrics or {}).items()}
        if metrics and not bool(torch.stack([torch.isfinite(value).all() for value in metrics.values()]).all()):
            key = next(key for key, value in metrics.items() if not torch.isfinite(value).all())
            self._fail(f"non-finite value in '{key}' at step {self.steps}")
        for key, value in metrics.items():
            self._store(key, value)

    def _fail(self, message):
        saved = ""
        if self.path is not None:
            saved = f"; last checkpoint: {self.save()}"
        raise TrainingError(message + saved)

    def _end_epoch(self):
        if self.test_environment is not None and self.test_episodes > 0:
            self._test()
        self.epochs += 1
        self._update_clock()  # the test time counts, as in Tonic
        for key, value in {
            "train/episodes": self.episodes, "train/epochs": self.epochs, "train/seconds": self.seconds,
            "train/epoch_seconds": self.epoch_seconds, "train/epoch_steps": self.steps_in_epoch,
            "train/steps": self.steps, "train/worker_steps": self.steps // self.workers,
            "train/steps_per_second": self.steps_in_epoch / max(self.epoch_seconds, 1e-9),
        }.items():
            self._store(key, value)
        self._call_hooks("epoch_end")
        if self.logger is not None:
            self.logger.dump()
        threads.check_sharing(self)  # one warning when other work slows the run
        self.steps_in_epoch = 0
        self._epoch_start, self.epoch_seconds = time.monotonic(), 0.0

    def _update_clock(self):
        now = time.monotonic()
        self.seconds, self.epoch_seconds = now - self._start, now - self._epoch_start

    def _test(self):
        env = self.test_environment
        policy = _FiniteActions(devices.OnDevice(self.agent.test_policy, self.device), "test/action")
        with set_exploration_type(self.agent.test_exploration), torch.no_grad():
            for _ in range(self.test_episodes):
                try:
                    episode = env.rollout(_episode_limit(env), policy,
                                          break_when_any_done=True, auto_reset=True)
                except FloatingPointError as error:  # a non-finite test action or observation
                    self._fail(f"{error} during the test at step {self.steps}")
                actions = episode.get("action")
                if actions.dim() == episode.dim():  # discrete actions: one index per step
                    actions = actions[..., None]
                actions = actions.reshape(-1, actions.shape[-1])  # finite: checked at each step
                for step_actions in actions.numpy():
                    self._store("test/action", step_actions, stats=True)
                self._store("test/episode_score", episode.get(("next", "reward")).sum().item(), stats=True)
                self._store("test/episode_length", episode.numel(), stats=True)

    # Checkpoints.
    def state_dict(self):
        return {"steps": self.steps, "epochs": self.epochs, "episodes": self.episodes,
                "steps_in_epoch": self.steps_in_epoch, "steps_since_save": self.steps_since_save,
                "seconds": self.seconds, "epoch_seconds": self.epoch_seconds,
                "scores": self.scores.tolist(), "lengths": self.lengths.tolist()}

    def load_state_dict(self, state):
        for key in ("steps", "epochs", "episodes", "steps_in_epoch", "steps_since_save",
                    "seconds", "epoch_seconds"):
            setattr(self, key, state[key])
        self.scores = np.asarray(state["scores"], np.float64)
        self.lengths = np.asarray(state["lengths"], np.int64)

    def save(self):
        """Writes checkpoints/step_<steps>.pt; returns its path."""
        # Reset before the state is written, so a resumed run counts to its next save from here.
        self.steps_since_save = self.steps % self.save_steps
        return self._write_checkpoint()

    def _write_checkpoint(self):
        """The checkpoint of the current state as it is (an interrupted run's, whose count to
        its next save goes on as if uninterrupted); returns its path."""
        path = checkpoint.path_for(self.path, self.steps)
        env_state, env_problem = _env_state(self.environment)
        test_env_state, test_env_problem = _env_state(self.test_environment)
        checkpoint.save({
            "agent": self.agent.state_dict(), "trainer": self.state_dict(),
            "rng": seeding.global_rng_state(), "env": env_state, "test_env": test_env_state,
            "env_problem": env_problem or (test_env_problem and f"the test env: {test_env_problem}"),
            "agent_class": type(self.agent).__name__,
            "device": str(self.device),
            "logger": self.logger.state_dict() if self.logger is not None else None,
        }, path, replace=self.replace_checkpoint)
        self._call_hooks("checkpoint", path=path)
        return path

    def load(self, state, exact=True):
        """Continues from a checkpoint's state (see `checkpoint.load`) when `run()` starts.

        An exact resume needs the envs' states in the checkpoint, fitting these envs. With
        `exact=False` a checkpoint without them is accepted: the envs and the trainer's episode
        counts then start new episodes, so the run continues, but not exactly. Returns why the
        resume is not exact, or None."""
        if state["trainer"]["scores"] is not None and len(state["trainer"]["scores"]) != self.workers:
            raise checkpoint.CheckpointError(
                f"the checkpoint has {len(state['trainer']['scores'])} workers, this run {self.workers}")
        problem = _env_problem(self.environment, state.get("env"), state.get("env_problem")) or _env_problem(
            self.test_environment, state.get("test_env"), state.get("env_problem"), "the test env: ")
        if problem is not None and exact:
            raise checkpoint.CheckpointError(f"exact resume needs the envs' state: {problem}; resume with "
                                             "--inexact-resume to continue the run in new episodes")
        self.load_state_dict(state["trainer"])
        if problem is not None:
            state = {**state, "env": None, "test_env": None}
            self.scores[:], self.lengths[:] = 0.0, 0
        self._resume_state = state
        return problem

    def _restore(self, state):
        saved = torch.device(state.get("device") or "cpu")
        if saved.type != self.device.type:
            Logger.warning(f"resuming a run trained on {saved} on {self.device}: the learning continues but not "
                           f"exactly (the generators' states do not carry over between device types: they "
                           f"restart from their seeds, and float results differ between devices)")
        replay = getattr(self.agent, "replay", None)
        if getattr(replay, "checkpoint", True) is False and state["trainer"]["steps"] > 0:
            Logger.warning(f"the replay is not in the checkpoints ({type(replay).__name__}(checkpoint=False)): "
                           f"the resumed run refills it from empty, so it does not continue exactly")
        self.agent.load_state_dict(state["agent"])
        seeding.set_global_rng_state(state["rng"])
        if self.logger is not None and state["logger"] is not None:
            self.logger.load_state_dict(state["logger"])


def _env_state(env):
    """(the env's state, None), or (None, why it has none): a resume then needs to be inexact."""
    if env is None:
        return None, None
    try:
        return env_states.get_state(env), None
    except NotImplementedError as error:  # (envs.state.StateError, or an env's own get_state refusing)
        return None, str(error) or f"{type(env).__name__}.get_state() is not implemented"


def _env_problem(env, state, reason, where=""):
    """Why the checkpoint's `state` does not restore onto `env` (one line), or None."""
    if env is None:
        return None
    if state is None:
        return f"the checkpoint holds no env state ({reason or 'its env gave none'})"
    problem = env_states.problem(env, state)
    return None if problem is None else where + problem


def _episode_limit(env):
    """The step limit of a test episode: the env's `max_episode_steps` (the Timeouts transform's),
    else a bound that only an env that never ends its episodes reaches."""
    limit = getattr(env, "max_episode_steps", None)
    return int(limit) if limit is not None else 10 ** 6


def _set_env_state(env, state, continue_episodes):
    if env is not None and state is not None:
        env_states.set_state(env, state, continue_episodes=continue_episodes)
