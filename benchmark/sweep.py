"""Runs every (agent, environment, seed) of a benchmark through `python -m tonic_trl.train`.

    python -m benchmark.sweep --agents NormalRandom OrnsteinUhlenbeck \\
        --environments Pendulum-v1 cartpole-swingup --seeds 0-2 \\
        --trainer "tonic_trl.Trainer(steps=100000, show_progress=False)" --root runs

Agents are snippets or names in `tonic_trl.agents` (`PPO` means
`tonic_trl.agents.PPO()`); environments are snippets or names: `Pendulum-v1`
(gymnasium), `walker-walk` (ControlSuite), `AntBulletEnv-v0` (Bullet). Write
`LABEL=SNIPPET` to choose the run folder's name. Seeds are `0-9`, `0,2,5` or both.

Each run is its own `python -m tonic_trl.train` process started in `--root`, so
its folder `<root>/<env>/<agent>/<seed>/` holds config.yaml, log.csv, checkpoints
and the process's output in sweep.log. Complete runs are skipped, interrupted
runs resume from their last checkpoint (`--path`), and a run that can't resume
(a log.csv but no checkpoint, or checkpoints but no log.csv) is moved aside to
`<root>/.sweep/discarded/<time>/` and started again. Runs go to a local pool of
`--workers` processes, or with `--backend ray --address HOST:PORT` one Ray task
per run to an existing cluster whose nodes share `--root` at the same path.

Exit codes: 0 every run is complete, 1 some runs failed (listed), 2 bad input,
130 interrupted (rerun the same command to go on).
"""

import argparse
import concurrent.futures
import contextlib
import csv
import datetime
import difflib
import logging
import math
import os
import re
import shlex
import signal
import socket
import subprocess
import sys
import threading
import time

OK, FAILED, BAD_INPUT, INTERRUPTED = 0, 1, 2, 130
SCORE = "test/episode_score/mean"
DISCARDED = os.path.join(".sweep", "discarded")
LOCKS = os.path.join(".sweep", "locks")

_IDENTIFIER = re.compile(r"^[A-Za-z_]\w*$")
_ENV_NAME = re.compile(r"^[\w.:/-]+$")  # no brackets, quotes or spaces: a name, not a snippet
_LABELLED = re.compile(r"^([\w.+-]+)=(.+)$", re.S)
_FOLDER = re.compile(r"^[\w.+-]+$")
_CONFIG_KEYS = ("agent", "environment", "test_environment", "trainer", "header", "parallel",
                "sequential", "seed", "name", "environment_name")


class BadInput(Exception):
    """Printed as one line `Error: ...`; exit code 2."""


# ---------------------------------------------------------------- input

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


# ---------------------------------------------------------------- one run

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


# ---------------------------------------------------------------- backends

def run_local(specs, workers, progress):
    registry = Registry()
    with concurrent.futures.ThreadPoolExecutor(max_workers=workers) as pool:
        pending = {pool.submit(execute, spec, registry): spec for spec in specs}
        try:
            while pending:
                finished, _ = concurrent.futures.wait(pending, timeout=1,
                                                      return_when=concurrent.futures.FIRST_COMPLETED)
                for future in finished:
                    spec = pending.pop(future)
                    try:
                        result = future.result()
                    except Exception as error:  # a bug or an OS error around the run, not in it
                        result = {"rel": spec["rel"], "status": "failed", "moved": None,
                                  "reason": f"{type(error).__name__}: {error}"}
                    progress.finish(result)
                progress.show(registry.running())
        except KeyboardInterrupt:
            for future in pending:
                future.cancel()
            registry.stop_all()
            raise


def import_ray():
    try:
        import ray
    except ImportError:
        raise BadInput("--backend ray needs Ray, which is not installed: pip install -e '.[ray]'") from None
    return ray


def connect_ray(address):
    ray = import_ray()
    if address != "auto":
        match = re.fullmatch(r"(?:ray://)?\[?([^\[\]]+?)\]?:(\d+)", address)
        if not match:
            raise BadInput(f"--address {address!r} is not HOST:PORT (or ray://HOST:PORT, or auto)")
        try:
            answered = answers_grpc(match.group(1), int(match.group(2)))
        except OSError as error:
            raise BadInput(f"cannot reach a Ray cluster at {address} ({error.strerror or error}): start one "
                           "with `ray start --head`, or check --address") from None
        if not answered:  # else ray.init waits for it for minutes
            raise BadInput(f"{address} accepts connections but does not answer as a Ray cluster (no gRPC "
                           f"reply within {PROBE_SECONDS} s): check --address (the head's port, 6379 by default)")
    try:
        ray.init(address=address, logging_level=logging.ERROR, log_to_driver=False)
    except Exception as error:
        message = str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
        raise BadInput(f"cannot connect to the Ray cluster at {address}: {message}") from None
    return ray


PROBE_SECONDS = 10
# An HTTP/2 client's first bytes: the connection preface, then an empty SETTINGS frame.
_HTTP2_HELLO = b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n" + bytes([0, 0, 0, 4, 0, 0, 0, 0, 0])


def answers_grpc(host, port, timeout=None):
    """Whether host:port speaks gRPC, as Ray's head (GCS) and client server do: a gRPC server
    answers an HTTP/2 client with a SETTINGS frame. Raises OSError when nothing listens."""
    with socket.create_connection((host, port), timeout=5) as connection:
        connection.settimeout(PROBE_SECONDS if timeout is None else timeout)
        try:
            connection.sendall(_HTTP2_HELLO)
            header = b""
            while len(header) < 9:  # a frame header: length (3 bytes), type, flags, stream id
                chunk = connection.recv(9 - len(header))
                if not chunk:
                    return False
                header += chunk
        except (socket.timeout, ConnectionError):
            return False
    return header[3] == 4


def run_ray(ray, specs, cpus, progress):
    import ray.cloudpickle
    module = sys.modules[execute.__module__]
    if module.__name__ != "__main__":  # nodes need not have this checkout: ship the code
        ray.cloudpickle.register_pickle_by_value(module)
    # A node lost mid-run is retried by Ray; the retry resumes the run from its checkpoint.
    task = ray.remote(execute).options(num_cpus=cpus, max_retries=3)
    futures = {task.remote(spec): spec for spec in specs}
    pending = list(futures)
    try:
        while pending:
            finished, pending = ray.wait(pending, num_returns=1, timeout=1.0)
            for future in finished:
                try:
                    result = ray.get(future)
                except Exception as error:
                    text = str(error).strip().splitlines()
                    result = {"rel": futures[future]["rel"], "status": "failed", "moved": None,
                              "reason": f"{type(error).__name__}: {text[-1] if text else ''}"}
                progress.finish(result)
            progress.show(len(pending))
    except KeyboardInterrupt:
        for future in pending:
            ray.cancel(future)  # KeyboardInterrupt in the task, which stops its train process
        # Give the tasks time to stop their trainings before this driver goes.
        ray.wait(pending, num_returns=len(pending), timeout=30)
        raise


class Progress:
    """A bar over the sweep's runs, with done / running / failed counts."""

    def __init__(self, total, skipped, running_label):
        import tqdm
        self.done, self.failed, self.results, self.running_label = 0, 0, [], running_label
        self.terminal = sys.stderr.isatty()
        # Off a terminal (a log file), a line only when something changes.
        self.bar = tqdm.tqdm(total=total, initial=skipped, unit="run", file=sys.stderr, dynamic_ncols=True,
                             mininterval=1 if self.terminal else 0, desc="sweep")
        self.skipped, self.running, self.postfix = skipped, 0, None
        self.show(0)

    def finish(self, result):
        self.results.append(result)
        if result["status"] == "failed":
            self.failed += 1
            self.bar.write(f"failed: {result['rel']}: {result['reason']}", file=sys.stderr)
        elif result["status"] == "skipped":
            self.skipped += 1
        else:
            self.done += 1
        self.running = max(self.running - 1, 0)
        self.show(self.running, refresh=False)
        self.bar.update(1)

    def show(self, running, refresh=True):
        self.running = running
        postfix = f"done {self.done}, skipped {self.skipped}, {self.running_label} {running}, failed {self.failed}"
        if postfix != self.postfix or (refresh and self.terminal):  # on a terminal the clock ticks
            self.bar.set_postfix_str(postfix, refresh=refresh)
            self.postfix = postfix

    def close(self):
        self.bar.close()


# ---------------------------------------------------------------- report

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


# ---------------------------------------------------------------- command line

class _Parser(argparse.ArgumentParser):
    def error(self, message):
        raise BadInput(f"{message} (see --help)")


def parser():
    parser = _Parser(prog="python -m benchmark.sweep", description=__doc__.split("\n\n")[0],
                     formatter_class=argparse.RawDescriptionHelpFormatter,
                     epilog="\n\n".join(__doc__.split("\n\n")[1:]))
    add = parser.add_argument
    add("--agents", "--agent", nargs="+", required=True, metavar="AGENT",
        help="names in tonic_trl.agents (PPO) or snippets; LABEL=SNIPPET names the run folder")
    add("--environments", "--environment", "--envs", "--env", nargs="+", required=True, metavar="ENV",
        help="Pendulum-v1, walker-walk, AntBulletEnv-v0 or snippets; LABEL=SNIPPET names the folder")
    add("--seeds", nargs="+", default=["0"], help="e.g. 0-9, 0,2,5 (default: 0)")
    add("--trainer", default="tonic_trl.Trainer()", help="trainer snippet (default: tonic_trl.Trainer())")
    add("--header", help="Python code run before the snippets are evaluated, as in train")
    add("--parallel", type=int, default=1, help="passed to train")
    add("--sequential", type=int, default=1, help="passed to train")
    add("--root", default=".", help="folder of the run folders (default: the current folder)")
    add("--backend", choices=("local", "ray"), default="local")
    add("--workers", type=int, help="local runs at a time (default: the usable cores // --parallel)")
    add("--threads", type=int, help="torch threads per run, passed to train (default: train's own rule, "
        "tonic_trl/threads.py, locally; --cpus-per-run on Ray)")
    add("--address", help="Ray cluster: HOST:PORT, ray://HOST:PORT or auto (default: auto)")
    add("--cpus-per-run", type=int, help="Ray CPUs reserved per run (default: --parallel)")
    add("--wandb", nargs="?", const="online", choices=("online", "offline"),
        help="log every run to Weights & Biases (grouped by env/agent: a group holds the seeds)")
    add("--wandb_project", help="W&B project of the runs")
    add("--wandb_entity", help="W&B entity (user or team) of the runs")
    add("--score", default=SCORE, help=f"log.csv column of the final table (default: {SCORE})")
    add("--dry-run", action="store_true", help="print the commands, one per line, and run nothing")
    return parser


def plan(args):
    if args.backend != "ray" and (args.address or args.cpus_per_run):
        raise BadInput("--address and --cpus-per-run are for --backend ray")
    if (args.wandb_project or args.wandb_entity) and not args.wandb:
        raise BadInput("--wandb_project and --wandb_entity are for W&B runs: add --wandb (or --wandb offline)")
    if args.backend == "ray" and args.workers:
        raise BadInput("--workers is for the local backend: on Ray, --cpus-per-run sets how many runs fit a node")
    for flag in ("parallel", "sequential", "workers", "threads", "cpus_per_run"):
        value = getattr(args, flag)
        if value is not None and value < 1:
            raise BadInput(f"--{flag.replace('_', '-')} must be at least 1, not {value}")
    seeds = parse_seeds(args.seeds)
    root = os.path.abspath(args.root)
    if os.path.exists(root) and not os.path.isdir(root):
        raise BadInput(f"--root {args.root} is not a folder")
    agents, envs, max_steps = resolve(args)
    cores = cpu_count()
    if args.backend == "ray":
        workers, cpus = None, args.cpus_per_run or args.parallel
        threads = args.threads or cpus
    else:  # the runs apply tonic_trl/threads.py's rule themselves
        from tonic_trl.threads import default_runs
        workers, cpus = args.workers or default_runs(cores, args.parallel), None
        threads = args.threads
    stamp = datetime.datetime.now().strftime("%Y%m%d-%H%M%S")
    specs = []
    for env_name, env in envs:
        for agent_name, agent in agents:
            for seed in seeds:
                specs.append({"root": root, "rel": os.path.join(env_name, agent_name, str(seed)),
                              "agent": agent, "environment": env, "trainer": args.trainer,
                              "header": args.header, "parallel": args.parallel, "sequential": args.sequential,
                              "seed": seed, "name": agent_name, "environment_name": env_name,
                              "max_steps": max_steps, "threads": threads, "threads_asked": args.threads, "stamp": stamp,
                              "wandb": args.wandb, "wandb_project": args.wandb_project,
                              "wandb_entity": args.wandb_entity})
    states = [state_of(spec) for spec in specs]
    conflicts = [detail for action, detail in states if action == "conflict"]
    if conflicts:
        more = f" (and {len(conflicts) - 1} more)" if len(conflicts) > 1 else ""
        raise BadInput(conflicts[0] + more)
    return specs, states, agents, envs, seeds, workers, cpus, threads


def command_line(spec, resume):
    return f"cd {shlex.quote(spec['root'])} && {shlex.join([sys.executable, *train_arguments(spec, resume)])}"


def local_threads(threads, requested, parallel):
    """What the summary line says of a local run's torch threads."""
    if requested is not None:
        return f"{threads} thread(s) (--threads)"
    from tonic_trl.threads import DEFAULT_THREADS
    return f"{threads or DEFAULT_THREADS} thread(s) (tonic_trl/threads.py's rule)"


def main(argv=None):
    try:
        args = parser().parse_args(argv)
        specs, states, agents, envs, seeds, workers, cpus, threads = plan(args)
        ray = None
        if args.backend == "ray":
            if args.dry_run:  # no cluster needed, but say now that Ray is missing
                import_ray()
            else:
                ray = connect_ray(args.address or "auto")
    except BadInput as error:
        print(f"Error: {error}", file=sys.stderr)
        return BAD_INPUT

    if args.dry_run:
        for spec, (action, detail) in zip(specs, states):
            path = os.path.join(spec["root"], spec["rel"])
            if action == "done":
                print(f"# {path}: complete ({detail}), skipped")
                continue
            if action == "restart":
                print(f"# {path}: {detail}: it would be moved aside to {discarded_path(spec)}")
            elif action == "resume":
                print(f"# {path}: resumes {detail}")
            print(command_line(spec, action == "resume"))
        return OK

    todo = [spec for spec, (action, _) in zip(specs, states) if action != "done"]
    try:
        os.makedirs(specs[0]["root"], exist_ok=True)
    except OSError as error:
        print(f"Error: can't create --root {args.root}: {error.strerror or error}", file=sys.stderr)
        return BAD_INPUT
    counts = {action: sum(state[0] == action for state in states) for action in ("done", "resume", "restart", "new")}
    where = (f"Ray at {args.address or 'auto'}, {cpus} CPU(s) and {threads} thread(s) per run" if ray
             else f"{min(workers, max(len(todo), 1))} worker(s) of {local_threads(threads, args.threads, args.parallel)}")
    print(f"Sweep of {len(agents)} agent(s) x {len(envs)} env(s) x {len(seeds)} seed(s) = {len(specs)} runs "
          f"in {specs[0]['root']}: {counts['done']} complete, {counts['resume']} to resume, "
          f"{counts['restart']} to restart, {counts['new']} new; {where}", file=sys.stderr, flush=True)
    progress = Progress(len(specs), counts["done"], "queued/running" if ray else "running")
    try:
        if todo:
            if ray:
                run_ray(ray, todo, cpus, progress)
            else:
                run_local(todo, min(workers, len(todo)), progress)
    except KeyboardInterrupt:
        progress.close()
        print("Interrupted: rerun the same command to resume the runs from their checkpoints", file=sys.stderr)
        return INTERRUPTED
    finally:
        progress.close()
        if ray is not None:
            ray.shutdown()

    print(table(specs, agents, envs, seeds, args.score))
    waited = [result for result in progress.results if result.get("waited")]
    if waited:
        print(f"{len(waited)} run(s) waited for another sweep that was running them")
    moved = [result["moved"] for result in progress.results if result.get("moved")]
    if moved:
        print(f"Moved {len(moved)} incomplete run(s) aside, under "
              f"{os.path.join(specs[0]['root'], DISCARDED, specs[0]['stamp'])} (delete them when not needed)")
    failed = [result for result in progress.results if result["status"] == "failed"]
    if failed:
        print(f"{len(failed)} of {len(specs)} runs failed (their output is in sweep.log in each run folder):")
        for result in failed:
            print(f"  {os.path.join(specs[0]['root'], result['rel'])}: {result['reason']}")
        return FAILED
    return OK


def _terminate(signum, frame):
    raise KeyboardInterrupt


if __name__ == "__main__":
    signal.signal(signal.SIGTERM, _terminate)
    sys.exit(main())
