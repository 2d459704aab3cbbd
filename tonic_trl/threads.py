"""How many CPU threads torch uses in a tonic_trl process: the one place of the rule.

The rule (`default_threads`): a run that has the cores it may use to itself when it starts, on
the CPU, gives torch up to `ALONE_THREADS` intra-op threads; every other run (other work
running, a GPU run) gives it one. Each `--parallel` env worker process uses one. The default
networks are small: for a run alone on an idle machine two threads are a little faster than one
(1.05x on the README's job), but as soon as other work (another run, a test suite) shares the
cores, the threads of every op wait for each other and the run slows down several times
(benchmark/results/threads.md). Whether the cores are free
is read once, at the start (`busy_cores`: the other runnable tasks, the median of a few looks at
the kernel's count), so runs started together see each other and take one thread each. The
count used is recorded in config.yaml and a resume keeps it, so a run's numbers do not depend on
what else ran when it resumed.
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
ALONE_THREADS = 2  # the most measured on this project's machines (benchmark/results/threads.md)
ALONE_BUSY = 0.5  # cores kept busy by other work below which a run counts as alone


class ThreadsError(ValueError):
    """A thread count that can't be used; the message says which and why."""


def default_threads(cores, workers, device, busy=0.0):
    """The trainer's torch thread count when none is asked for, from the cores this process may
    use, its number of env worker processes, the agent's device ('cpu', 'cuda', ...) and how many
    cores other work kept busy as the run started (`busy_cores`; None: unknown): up to
    `ALONE_THREADS` for a CPU run that has its cores to itself (less than half a core busy),
    else one (the module's docstring says why). The workers step while the trainer waits for
    them, so they do not count against it. `cores` bounds a count asked for (`choose`);
    `default_runs` counts the workers."""
    if cores < 1 or workers < 1:
        raise ValueError(f"cores and workers must be at least 1, not {cores} and {workers}")
    if str(device).split(":")[0] != "cpu":  # a GPU run's CPU work (envs, acting glue) is small
        return 1
    alone = busy is not None and busy < ALONE_BUSY
    return min(cores, ALONE_THREADS) if alone else 1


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


def choose(requested, cores, workers, device, busy=0.0):
    """(threads, warning): the requested count (see `parse`) kept to `cores`, or the default
    rule's; `warning` is a line saying what is used instead of the request, else None."""
    requested = parse(requested)
    if requested is None:
        return default_threads(cores, workers, device, busy), None
    if requested > cores:
        return cores, (f"--threads {requested} is more than the {cores} core(s) this process may use "
                       f"(its CPU affinity and cgroup quota): using {cores} thread(s)")
    return requested, None


def configure(requested, workers=1, device="cpu"):
    """Chooses the trainer's thread count (`choose`, on this process's usable cores), warns
    when it is not the requested one, applies it (`apply`) and returns it."""
    device = str(device or "cpu")
    busy = busy_cores() if parse(requested) is None and device.startswith("cpu") else 0.0
    threads, warning = choose(requested, usable_cores(), workers, device, busy)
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


# What else runs.
def busy_cores(looks=5, interval=0.01, stat_file="/proc/stat"):
    """How many cores other work keeps busy now: the kernel's count of runnable tasks
    (`procs_running`), less this process's running thread, the median of `looks` looks
    `interval` seconds apart; None where the kernel does not say."""
    import time
    counts = []
    for look in range(looks):
        fields = _read(stat_file) or []
        if "procs_running" not in fields:
            return None
        counts.append(max(0, int(fields[fields.index("procs_running") + 1]) - 1))
        if look + 1 < looks:
            time.sleep(interval)
    return sorted(counts)[len(counts) // 2]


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
