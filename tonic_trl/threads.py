"""How many CPU threads torch uses in a tonic_trl process: the one place of the rule.

The rule (`default_threads`): without `--threads N`, a run gives torch one intra-op thread, on
every device, and so does each `--parallel` env worker process. The default networks are small:
as soon as other work (another run, a test suite) shares the cores, the threads of every op wait
for each other and a run slows down several times, while two threads gain only 1.05x for a run
alone on an idle machine (benchmark/results/threads.md). The rule is a pure function of the
run's settings, never of what else runs when it starts: a thread count changes the order of
float sums, so a rule that read the machine's load would give one command different numbers on
a busy machine and on an idle one. The count used is recorded in config.yaml and a resume keeps
it.
More threads are for `--threads N`, which is kept to the cores this process may use (its CPU
affinity, lowered by a cgroup CPU quota).
OpenMP threads wait passively (`OMP_WAIT_POLICY=PASSIVE` unless it is set): a waiting thread
sleeps instead of spinning on a core that another thread or run needs. OpenMP reads it once,
when torch loads, so `tonic_trl/__init__.py` sets it before anything imports torch.

This module imports torch only inside its functions, for that reason.
"""

import math
import os
import weakref

COUNT_VARIABLES = ("OMP_NUM_THREADS", "MKL_NUM_THREADS")
WAIT_POLICY_VARIABLE = "OMP_WAIT_POLICY"
WORKER_THREADS = 1
DEFAULT_THREADS = 1


class ThreadsError(ValueError):
    """A thread count that can't be used; the message says which and why."""


def default_threads(cores, workers, device):
    """The trainer's torch thread count when none is asked for, from the cores this process may
    use, its number of env worker processes and the agent's device ('cpu', 'cuda', ...):
    `DEFAULT_THREADS` (the module's docstring says why). The workers step while the trainer
    waits for them, so they do not count against it. `cores` bounds a count asked for
    (`choose`); `default_runs` counts the workers."""
    if cores < 1 or workers < 1:
        raise ValueError(f"cores and workers must be at least 1, not {cores} and {workers}")
    return DEFAULT_THREADS


def default_runs(cores, workers):
    """How many runs of `workers` env processes each fit `cores` at once (a sweep's local pool):
    a run's workers step at the same time, and its trainer, one thread, while they wait."""
    return max(1, cores // workers)


def parse(value, flag="--threads"):
    """A requested thread count as an int >= 1 (None stays None); ThreadsError otherwise."""
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, str)):
        raise ThreadsError(f"{flag} {value!r}: give a whole number of threads, at least 1")
    try:
        count = int(value)
    except ValueError:
        raise ThreadsError(f"{flag} {value!r}: give a whole number of threads, at least 1") from None
    if count < 1:
        raise ThreadsError(f"{flag} {count}: a run needs at least 1 thread")
    return count


def choose(requested, cores, workers, device):
    """(threads, warning): the requested count (see `parse`) kept to `cores`, or the default
    rule's; `warning` is a line saying what is used instead of the request, else None."""
    requested = parse(requested)
    if requested is None:
        return default_threads(cores, workers, device), None
    if requested > cores:
        return cores, (f"--threads {requested} is more than the {cores} core(s) this process may use "
                       f"(its CPU affinity and cgroup quota): using {cores} thread(s)")
    return requested, None


def configure(requested, workers=1, device="cpu"):
    """Chooses the trainer's thread count (`choose`, on this process's usable cores), warns
    when it is not the requested one, applies it (`apply`) and returns it."""
    threads, warning = choose(requested, usable_cores(), workers, str(device or "cpu"))
    if warning is not None:
        from tonic_trl.logger import Logger
        Logger.warning(warning)
    apply(threads)
    return threads


def apply(threads):
    """Sets torch's intra-op threads in this process, and the OpenMP/MKL variables that the
    processes it starts read as their torch loads."""
    for variable in COUNT_VARIABLES:
        os.environ[variable] = str(threads)
    passive_wait()
    import torch
    torch.set_num_threads(threads)


def for_worker():
    """In an env worker process: one torch thread (`WORKER_THREADS`)."""
    apply(WORKER_THREADS)


def passive_wait():
    """OMP_WAIT_POLICY=PASSIVE unless it is set; effective for torch only before it loads."""
    os.environ.setdefault(WAIT_POLICY_VARIABLE, "PASSIVE")


# The cores this process may use.
def usable_cores(cgroup_root="/sys/fs/cgroup", cgroup_file="/proc/self/cgroup"):
    """The CPUs in this process's affinity mask, lowered to a cgroup CPU quota (whole cores,
    at least 1) where one is set."""
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        cores = os.cpu_count() or 1
    quota = cgroup_quota(cgroup_root, cgroup_file)
    if quota is not None:
        cores = min(cores, max(1, math.floor(quota)))
    return max(cores, 1)


def cgroup_quota(root="/sys/fs/cgroup", cgroup_file="/proc/self/cgroup"):
    """The smallest CPU quota, in cores, on this process's cgroup and its ancestors (cgroup v2's
    cpu.max, v1's cpu.cfs_quota_us / cpu.cfs_period_us); None when none is set or readable."""
    try:
        with open(cgroup_file) as file:
            lines = file.read().splitlines()
    except OSError:
        return None
    quotas = []
    for line in lines:
        parts = line.split(":", 2)
        if len(parts) != 3:
            continue
        _, controllers, path = parts
        if controllers == "":  # v2: one hierarchy, at the root or under unified/ (hybrid)
            folders = (root, os.path.join(root, "unified"))
            read = _v2_quota
        elif "cpu" in controllers.split(","):
            folders = (os.path.join(root, controllers), os.path.join(root, "cpu"))
            read = _v1_quota
        else:
            continue
        for folder in folders:
            quotas += [quota for quota in map(read, _with_ancestors(folder, path)) if quota is not None]
    return min(quotas) if quotas else None


def _with_ancestors(folder, path):
    """`folder`/`path` and each folder above it up to `folder` (a container may see only part)."""
    parts = [part for part in path.split("/") if part]
    return [os.path.join(folder, *parts[:depth]) for depth in range(len(parts), -1, -1)]


def _read(file):
    try:
        with open(file) as handle:
            return handle.read().split()
    except OSError:
        return None


def _v2_quota(folder):
    fields = _read(os.path.join(folder, "cpu.max"))
    if not fields or fields[0] == "max":
        return None
    period = int(fields[1]) if len(fields) > 1 else 100000
    return int(fields[0]) / period


def _v1_quota(folder):
    quota, period = _read(os.path.join(folder, "cpu.cfs_quota_us")), _read(os.path.join(folder, "cpu.cfs_period_us"))
    if not quota or not period or int(quota[0]) <= 0:
        return None
    return int(quota[0]) / int(period[0])


# Sharing, seen from the scheduler.
SHARED_WAIT = 0.5  # waiting for a core half as long as running: at most 2/3 of the CPU the run wanted
SHARED_MINIMUM_SECONDS = 2.0  # of running time in an epoch: shorter ones say too little


def scheduler_seconds(task_folder="/proc/self/task"):
    """(running, waiting): seconds this process's threads ran on a core and waited, runnable, for
    one (Linux's per-thread schedstat), summed; None where the scheduler does not say."""
    running = waiting = 0
    try:
        tasks = os.listdir(task_folder)
    except OSError:
        return None
    for task in tasks:
        fields = _read(os.path.join(task_folder, task, "schedstat"))
        if fields and len(fields) >= 2:
            running, waiting = running + int(fields[0]), waiting + int(fields[1])
    if running == 0:
        return None
    return running / 1e9, waiting / 1e9


class SharingCheck:
    """Warns once when, between two calls, this process waited for a core at least
    SHARED_WAIT of the time it ran: other work shares its cores and slows it down. The
    first call only takes the first reading."""

    def __init__(self, read=None):
        self.read = read or scheduler_seconds
        self.last, self.warned = None, False

    def __call__(self, threads=None, cores=None):
        """Returns the warning given now, else None."""
        if self.warned:
            return None
        now, last = self.read(), self.last
        self.last = now
        if now is None or last is None:
            return None
        running, waiting = now[0] - last[0], now[1] - last[1]
        if running < SHARED_MINIMUM_SECONDS or waiting < SHARED_WAIT * running:
            return None
        self.warned = True
        threads = threads if threads is not None else _torch_threads()
        cores = cores if cores is not None else usable_cores()
        advice = "use --threads 1 and " if threads > 1 else ""
        load = f"load average {os.getloadavg()[0]:.1f} on " if hasattr(os, "getloadavg") else ""
        message = (f"this run waited for a CPU core {waiting / running:.0%} as long as it ran over the last "
                   f"epoch ({load}{cores} usable core(s)): other work shares its cores and slows it; "
                   f"{advice}run at most {cores} such run(s) at once (benchmark/sweep.py --workers {cores} "
                   f"queues the rest): together they take no longer, and each one less")
        from tonic_trl.logger import Logger
        Logger.warning(message)
        return message


def _torch_threads():
    import torch
    return torch.get_num_threads()


_checks = weakref.WeakKeyDictionary()


def check_sharing(trainer):
    """The trainer's call at each epoch's end: one `SharingCheck` per trainer, from its first epoch."""
    if trainer not in _checks:
        _checks[trainer] = SharingCheck()
    return _checks[trainer]()
