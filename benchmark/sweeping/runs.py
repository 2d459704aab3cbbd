"""One run of a sweep: its `python -m tonic_trl.train` arguments, the state of its folder (new,
complete, interrupted, unusable), its lock, and its process."""

import contextlib
import datetime
import os
import shlex
import signal
import socket
import subprocess
import sys
import threading
import time

DISCARDED = os.path.join(".sweep", "discarded")
LOCKS = os.path.join(".sweep", "locks")
_CONFIG_KEYS = ("agent", "environment", "test_environment", "trainer", "header", "parallel",
                "sequential", "seed", "name", "environment_name")


def cpu_count():
    """The cores this process may use (affinity and cgroup quota: `tonic_trl.threads`)."""
    from tonic_trl.threads import usable_cores
    return usable_cores()


def train_arguments(spec, resume):
    """The `python -m tonic_trl.train` arguments of a run (after the interpreter)."""
    threads = [] if spec["threads"] is None else ["--threads", str(spec["threads"])]
    if resume:  # the run keeps the count it used, unless --threads asks for one
        asked = [] if spec.get("threads_asked") is None else ["--threads", str(spec["threads_asked"])]
        return ["-m", "tonic_trl.train", "--path", spec["rel"], "--checkpoint", "last", *asked]
    arguments = ["-m", "tonic_trl.train", "--agent", spec["agent"], "--environment", spec["environment"],
                 "--trainer", spec["trainer"], "--seed", str(spec["seed"]), "--name", spec["name"],
                 "--environment_name", spec["environment_name"]]
    if spec["header"]:
        arguments += ["--header", spec["header"]]
    arguments += threads
    if (spec["parallel"], spec["sequential"]) != (1, 1):
        arguments += ["--parallel", str(spec["parallel"]), "--sequential", str(spec["sequential"])]
    if spec.get("wandb"):  # a resume continues the run's W&B run by itself
        arguments += ["--wandb", spec["wandb"]]
        for key in ("project", "entity"):
            if spec.get(f"wandb_{key}"):
                arguments += [f"--wandb_{key}", spec[f"wandb_{key}"]]
    return arguments


def state_of(spec):
    """(action, detail): 'new', 'done', 'resume', 'restart' or 'conflict' for the run's folder."""
    import yaml

    from tonic_trl.checkpoint import available_steps
    path = os.path.join(spec["root"], spec["rel"])
    if not os.path.isdir(path):
        return "new", ""
    log = os.path.join(path, "log.csv")
    has_log = os.path.isfile(log) and os.path.getsize(log) > 0
    steps = available_steps(path)
    config, config_file = None, os.path.join(path, "config.yaml")
    if os.path.isfile(config_file):
        try:
            with open(config_file) as file:
                config = yaml.safe_load(file)
        except (OSError, yaml.YAMLError):
            config = None
        if isinstance(config, dict):
            mismatch = _mismatch(config, spec)
            if mismatch:
                return "conflict", mismatch
        else:
            config = None
    if not has_log and not steps:
        return "new", ""
    if config is None:
        return "restart", "no readable config.yaml"
    if not has_log:
        return "restart", f"checkpoints up to step {steps[-1]} but no log.csv"
    if not steps:
        return "restart", "a log.csv but no checkpoint"
    if steps[-1] >= spec["max_steps"]:
        return "done", f"step {steps[-1]}"
    return "resume", f"from step {steps[-1]}"


def _mismatch(config, spec):
    resolved = config.get("resolved", config)
    expected = {key: spec[key] for key in _CONFIG_KEYS if key != "test_environment"}
    expected["test_environment"] = spec["environment"]
    for key in _CONFIG_KEYS:
        if resolved.get(key) != expected[key]:
            return (f"{os.path.join(spec['root'], spec['rel'])} holds a run with another {key} "
                    f"({resolved.get(key)!r}; this sweep: {expected[key]!r}): move it away or use another --root")
    return None


def discarded_path(spec):
    return os.path.join(spec["root"], DISCARDED, spec["stamp"], spec["rel"])


def move_aside(spec):
    """Moves an incomplete run folder to .sweep/discarded/<time>/...; its log.csv is renamed
    log.csv.discarded there, so that plot, which searches folders for log.csv, skips it."""
    source, target = os.path.join(spec["root"], spec["rel"]), discarded_path(spec)
    suffix = 1
    while os.path.exists(target):
        target, suffix = f"{discarded_path(spec)}.{suffix}", suffix + 1
    os.makedirs(os.path.dirname(target), exist_ok=True)
    os.rename(source, target)
    log = os.path.join(target, "log.csv")
    if os.path.exists(log):
        os.rename(log, log + ".discarded")
    return target


class Registry:
    """The local train processes running now, so that an interrupt can stop them cleanly."""

    def __init__(self):
        self.lock, self.processes, self.stopping = threading.Lock(), set(), False

    def running(self):
        with self.lock:
            return len(self.processes)

    def stop_all(self):
        with self.lock:
            self.stopping = True
            processes = list(self.processes)
        for process in processes:  # all signalled first, so that they save their checkpoints together
            if process.poll() is None:
                process.send_signal(signal.SIGINT)
        for process in processes:
            _stop(process, signalled=True)


STOP_SECONDS = 300  # for a run to finish its batch and write its interrupt checkpoint


def _stop(process, signalled=False):
    """One SIGINT: train finishes its batch, saves a checkpoint there and exits, and the run
    resumes from it; killed if it has not ended within STOP_SECONDS."""
    if process.poll() is None:
        if not signalled:
            process.send_signal(signal.SIGINT)
        try:
            process.wait(timeout=STOP_SECONDS)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()


def _last_error(sweep_log):
    try:
        with open(sweep_log, errors="replace") as file:
            lines = [line.strip() for line in file.read().splitlines()[-200:]]
    except OSError:
        return ""
    lines = [line for line in lines if line and not line.startswith("====")]
    for line in reversed(lines):
        if line.startswith("Error") or "Error:" in line:
            return line
    return lines[-1] if lines else ""


def execute(spec, registry=None):
    """Brings one run to completion, from whatever its folder holds now; runs on the node that
    runs it (a local worker thread with the pool's Registry, or a Ray task). Returns a plain dict."""
    started = time.monotonic()
    result = {"rel": spec["rel"], "status": "failed", "action": None, "returncode": None, "reason": "",
              "moved": None, "node": socket.gethostname()}
    root = spec["root"]
    if not os.path.isdir(root):
        result["reason"] = (f"the root {root} does not exist on {result['node']}: it must be on storage that "
                            "every node shares, at the same path")
        return result
    with run_lock(spec, registry) as waited:
        if waited is None:
            result["reason"] = "interrupted while it waited for another sweep to finish it"
            return result
        return _execute_locked(spec, registry, result, started, waited)


def lock_path(spec):
    return os.path.join(spec["root"], LOCKS, spec["rel"] + ".lock")


@contextlib.contextmanager
def run_lock(spec, registry=None, poll=1.0):
    """Holds the run's lock in `<root>/.sweep/locks/` from its state check to its end, so that
    two sweeps on one root never run the same run at once (the second waits, then finds it
    complete). Gives the seconds waited, or None if the sweep was interrupted meanwhile. The
    OS releases the lock of a process that dies, even on kill -9; on a shared file system it
    needs working fcntl locks (NFSv4 has them)."""
    try:
        import fcntl
    except ImportError:  # Windows: no lock
        yield 0.0
        return
    path = lock_path(spec)
    os.makedirs(os.path.dirname(path), exist_ok=True)
    started = time.monotonic()
    with open(path, "a+") as file:
        while True:
            try:
                fcntl.flock(file, fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except OSError:
                if registry is not None and registry.stopping:
                    yield None
                    return
                time.sleep(poll)
        try:
            yield time.monotonic() - started
        finally:
            fcntl.flock(file, fcntl.LOCK_UN)


def _execute_locked(spec, registry, result, started, waited):
    root = spec["root"]
    action, detail = state_of(spec)
    result["action"] = action
    if waited > 1:
        result["waited"] = waited
    if action == "done":
        result.update(status="skipped", reason=detail)
        return result
    if action == "conflict":
        result["reason"] = detail
        return result
    notes = []
    if action == "restart":
        result["moved"] = move_aside(spec)
        notes.append(f"{detail}: moved aside to {result['moved']}")
    path = os.path.join(root, spec["rel"])
    os.makedirs(path, exist_ok=True)
    if action == "resume":
        from tonic_trl.checkpoint import available_steps
        notes.append(f"resuming from step {available_steps(path)[-1]}")  # train drops log rows past it
    if waited > 1:
        notes.append(f"after waiting {waited:.0f} s for another sweep's run of it")
    environment = dict(os.environ)
    # The train process dies with this one (a lost Ray worker): its retry then resumes from
    # the last checkpoint instead of racing an orphan for the run folder.
    from tonic_trl.train import PARENT_VARIABLE
    environment[PARENT_VARIABLE] = str(os.getpid())
    command = [sys.executable, *train_arguments(spec, action == "resume")]
    sweep_log = os.path.join(path, "sweep.log")
    with open(sweep_log, "a") as log:
        log.write(f"==== {datetime.datetime.now().isoformat(timespec='seconds')} on {result['node']} "
                  f"(sweep process {os.getpid()}), "
                  f"{action}{': ' + '; '.join(notes) if notes else ''}\n==== cd {shlex.quote(root)} && "
                  f"{shlex.join(command)}\n")
        log.flush()
        lock = registry.lock if registry is not None else contextlib.nullcontext()
        with lock:
            if registry is not None and registry.stopping:
                result["reason"] = "interrupted before it started"
                return result
            # Its own session: a Ctrl-C on the terminal reaches the sweep alone, which then sends each
            # run exactly one SIGINT (a second one would stop a run before its interrupt checkpoint).
            process = subprocess.Popen(command, cwd=root, env=environment, stdin=subprocess.DEVNULL,
                                       stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
            if registry is not None:
                registry.processes.add(process)
        try:
            returncode = process.wait()
        except KeyboardInterrupt:  # a cancelled Ray task
            _stop(process)
            raise
        finally:
            if registry is not None:
                with registry.lock:
                    registry.processes.discard(process)
        log.write(f"==== exit {returncode} after {time.monotonic() - started:.1f} s\n")
    result["returncode"] = returncode
    after, detail = state_of(spec)
    if returncode == 0 and after == "done":
        result["status"] = "done"
    elif returncode == 0:
        result["reason"] = f"exited 0 but the run is not complete ({after} {detail})".strip()
    else:
        result["reason"] = f"exit {returncode}: {_last_error(sweep_log)}"
    return result
