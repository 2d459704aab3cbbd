"""Where a sweep's runs go: a local pool of processes, or one Ray task per run on an existing
cluster; and the progress bar over runs."""

import concurrent.futures
import logging
import re
import socket
import sys

from benchmark.sweeping.inputs import BadInput
from benchmark.sweeping.runs import Registry, execute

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
