"""Per-epoch logging to a CSV file, the terminal, and optionally Weights & Biases.

Follows Tonic's logger (stats keys expand to mean/std/min/max/size, sorted columns,
an indented terminal table) but as a class, with crash-safe writes and resuming.
"""

import contextlib
import csv
import datetime
import io
import logging
import os
import secrets
import sys
import time

import numpy as np
import tqdm
import yaml

from tonic_trl.files import atomic_write_text


WANDB_RUN_FILE = "wandb.yaml"  # in the run folder: the W&B run's id and settings, for resumes
_WANDB_IDENTITY = ("id", "project", "entity", "group", "name")


class WandbError(RuntimeError):
    """W&B could not start or continue the run; the message says which and why."""


def stored_wandb_run(path):
    """The W&B run recorded in a run folder ({id, mode, project, ...}), or None."""
    file = os.path.join(os.fspath(path), WANDB_RUN_FILE)
    try:
        with open(file) as handle:
            record = yaml.safe_load(handle)
    except FileNotFoundError:
        return None
    except (OSError, yaml.YAMLError) as error:
        raise WandbError(f"{file} is unreadable ({type(error).__name__}): fix or delete it") from None
    if not isinstance(record, dict) or not record.get("id"):
        raise WandbError(f"{file} does not name a W&B run id: fix or delete it")
    return record


QUIET_VARIABLE = "TONIC_TRL_QUIET"  # set by quiet_libraries(), so that env worker processes are quiet too
_LEVEL_SET = {"torchrl": False}  # whether quiet_libraries() set RL_LOGGING_LEVEL (not the user)


def quiet_libraries(verbose=False):
    """The command-line scripts' output: without `verbose`, TorchRL logs warnings and errors
    only (not its INFO lines, e.g. the line each replay storage prints when it is filled
    first) unless RL_LOGGING_LEVEL says otherwise, and the simulators' import banners are
    dropped (`banners_dropped`). TorchRL's lines lose their colour codes off a terminal."""
    torchrl = logging.getLogger("torchrl")
    if verbose:
        os.environ.pop(QUIET_VARIABLE, None)
        if _LEVEL_SET["torchrl"]:
            os.environ.pop("RL_LOGGING_LEVEL", None)
            torchrl.setLevel(logging.INFO)  # TorchRL's default
            _LEVEL_SET["torchrl"] = False
    else:
        os.environ[QUIET_VARIABLE] = "1"
        if "RL_LOGGING_LEVEL" not in os.environ:
            os.environ["RL_LOGGING_LEVEL"] = "WARNING"  # read when torchrl is imported, here or in env workers
            torchrl.setLevel(logging.WARNING)  # where it is imported already
            _LEVEL_SET["torchrl"] = True
    for handler in torchrl.handlers:
        if isinstance(handler, logging.StreamHandler) and not _is_terminal(handler.stream):
            handler.setFormatter(logging.Formatter("%(asctime)s [%(name)s][%(levelname)s] %(message)s"))


def _is_terminal(stream):
    try:
        return bool(getattr(stream, "isatty", lambda: False)())
    except ValueError:  # a closed stream (the handler outlived it)
        return False


@contextlib.contextmanager
def banners_dropped():
    """After quiet_libraries(), drops all that is printed on stdout and stderr inside the block:
    for an import whose C code prints a banner (pybullet's "build time" line, on stderr).
    Exceptions still propagate, after the streams are back."""
    if not os.environ.get(QUIET_VARIABLE) or os.name != "posix":
        yield
        return
    import ctypes
    streams = (sys.stdout, sys.stderr)
    for stream in streams:
        stream.flush()
    devnull = os.open(os.devnull, os.O_WRONLY)
    saved = [os.dup(fd) for fd in (1, 2)]
    for fd in (1, 2):
        os.dup2(devnull, fd)
    try:
        yield
    finally:
        for stream in streams:
            stream.flush()
        ctypes.CDLL(None).fflush(None)  # C's buffered lines go to /dev/null now, not to the streams later
        for fd, copy in zip((1, 2), saved):
            os.dup2(copy, fd)
            os.close(copy)
        os.close(devnull)


def _colour(text, code, stream):
    # Colours only on a terminal, so redirected logs stay plain text.
    if getattr(stream, "isatty", lambda: False)():
        return f"\033[{code}m{text}\033[0m"
    return text


def _format_value(value):
    if isinstance(value, (int, np.integer)) and not isinstance(value, bool):
        return f"{value:,}"
    if isinstance(value, (float, np.floating)):
        return f"{value:8.3g}"
    return str(value)


def format_table(row, width=60):
    """Tonic's table: one header line per key prefix, values right-aligned to `width`."""
    lines, previous = [], []
    for key in sorted(row):
        parts = key.split("/")
        parents = parts[:-1]
        for depth in range(len(parents)):
            # A prefix is new when it differs from the previous key's prefix at this depth.
            if parents[: depth + 1] != previous[: depth + 1]:
                lines.append("  " * depth + parents[depth].replace("_", " "))
        left = "  " * len(parents) + parts[-1].replace("_", " ")
        right = _format_value(row[key])
        lines.append(left + right.rjust(max(width - len(left), len(right) + 1)))
        previous = parents
    return "\n".join(lines)


def _to_numpy(value):
    if hasattr(value, "detach"):  # torch tensor, without importing torch here
        value = value.detach().cpu().numpy()
    return np.asarray(value, dtype=np.float64).ravel()


def _kept(value):
    """A tensor stays where it is (on a GPU: no host read) until the epoch's row; the rest
    becomes a float64 array now."""
    return value.detach() if hasattr(value, "detach") else _to_numpy(value)


def _concatenated(values):
    """One float64 array of a key's values; the tensors cross to the host in one copy."""
    tensors = [value for value in values if hasattr(value, "detach")]
    if tensors and len(tensors) == len(values) and len({tensor.device for tensor in tensors}) == 1:
        import torch
        return torch.cat([tensor.reshape(-1) for tensor in tensors]).double().cpu().numpy()
    return np.concatenate([_to_numpy(value) for value in values])


def _after(row, column, step):
    try:
        return float(row[column]) > step
    except (IndexError, ValueError):
        return False


def _cell(value):
    return "" if value is None else str(value)  # str(float) is repr-exact


class Logger:
    def __init__(self, path, config=None, width=60, wandb=False, resume=False, show_table=True,
                 resume_step=None):
        self.path = os.fspath(path)
        self.csv_path = os.path.join(self.path, "log.csv")
        self.width = width
        self.show_table = show_table
        self.columns = []  # the header currently in log.csv
        self._values, self._stats = {}, {}
        self._bar = None
        self._start_time = time.monotonic()
        self._steps_origin = None
        self._wandb_run = None
        self._wandb_last_step = None  # the last step W&B got, kept in wandb.yaml

        # Check before writing anything, so a refused run leaves the old one untouched.
        exists = os.path.exists(self.csv_path) and os.path.getsize(self.csv_path) > 0
        if exists and not resume:
            raise FileExistsError(
                f"{self.csv_path} already exists: pass resume=True to append to it, "
                "or choose another path")
        os.makedirs(self.path, exist_ok=True)
        if exists:
            self._read_existing_header(resume_step)
        if config is not None:
            atomic_write_text(os.path.join(self.path, "config.yaml"),
                              yaml.safe_dump(config, sort_keys=True))
        if wandb:
            self._start_wandb({} if wandb is True else dict(wandb), config, resume)

    def _start_wandb(self, settings, config, resume):
        """Starts the W&B run, or continues the run folder's one (its id is in wandb.yaml)."""
        try:
            import wandb as wandb_module
        except ImportError:
            raise ImportError("wandb logging was asked for but wandb is not installed: "
                              "pip install wandb") from None
        stored = stored_wandb_run(self.path) if resume else None
        mode = settings.pop("mode", None) or os.environ.get("WANDB_MODE") or "online"
        # Absolute: wandb's service process may run in another working directory.
        kwargs = {"config": config, "dir": os.path.abspath(self.path), **settings, "mode": mode}
        if stored is not None:  # the same run: its identity can't change
            kwargs.update({key: stored[key] for key in _WANDB_IDENTITY if stored.get(key) is not None})
            # "must" fails where the server has not seen the run, as after an offline start.
            kwargs["resume"] = "must" if mode == stored.get("mode") == "online" else "allow"
            self._wandb_last_step = stored.get("last_step")
        else:
            kwargs["id"] = secrets.token_hex(6)  # not the seeded global generators
        self._wandb_record = {key: kwargs.get(key) for key in _WANDB_IDENTITY}
        self._wandb_record["mode"] = mode
        self._save_wandb_record()  # before init: a run killed during init keeps its id
        try:
            self._wandb_run = wandb_module.init(**kwargs)
        except Exception as error:
            text = str(error).strip().splitlines()
            raise WandbError(f"W&B could not start run {kwargs['id']} ({mode}): {type(error).__name__}: "
                             f"{text[0] if text else ''}") from None

    def _save_wandb_record(self):
        record = dict(self._wandb_record, last_step=self._wandb_last_step)
        atomic_write_text(os.path.join(self.path, WANDB_RUN_FILE), yaml.safe_dump(record, sort_keys=True))

    def _read_existing_header(self, resume_step=None):
        """Reads the header of an existing log. With `resume_step`, rows logged after that
        step are dropped: the resumed run writes them again (else they would appear twice)."""
        with open(self.csv_path, "rb+") as file:
            data = file.read()
            # A crash mid-append can leave a partial last line: drop it so new rows stay aligned.
            if not data.endswith(b"\n"):
                file.truncate(data.rfind(b"\n") + 1)
        with open(self.csv_path, newline="") as file:
            rows = list(csv.reader(file))
        self.columns = rows[0] if rows else []
        if resume_step is None or "train/steps" not in self.columns:
            return
        column = self.columns.index("train/steps")
        kept = [row for row in rows[1:] if not _after(row, column, resume_step)]
        if len(kept) < len(rows) - 1:
            text = io.StringIO()
            csv.writer(text, lineterminator="\n").writerows([self.columns, *kept])
            atomic_write_text(self.csv_path, text.getvalue())

    def store(self, key, value, stats=False):
        if key not in self._values:
            self._values[key], self._stats[key] = [], stats
        self._values[key].append(_kept(value))

    def state_dict(self):
        """The values stored since the last dump, so a mid-epoch checkpoint resumes its epoch."""
        return {"values": {key: [_to_numpy(array).tolist() for array in arrays]
                           for key, arrays in self._values.items()},
                "stats": dict(self._stats)}

    def load_state_dict(self, state):
        self._values = {key: [np.asarray(array, np.float64) for array in arrays]
                        for key, arrays in state["values"].items()}
        self._stats = dict(state["stats"])

    def _compute_row(self):
        row = {}
        for key, values in self._values.items():
            flat = _concatenated(values)
            if not self._stats[key]:
                row[key] = float(flat.mean()) if flat.size else float("nan")
                continue
            for name, function in ("mean", np.mean), ("std", np.std), ("min", np.min), ("max", np.max):
                row[f"{key}/{name}"] = float(function(flat)) if flat.size else float("nan")
            row[f"{key}/size"] = float(len(values))
        return row

    def dump(self):
        self._close_bar()  # so the table does not mix with the bar
        values = self._compute_row()
        columns = sorted(set(self.columns) | set(values))
        row = {key: values.get(key) for key in columns}

        if not columns:
            pass  # nothing was ever stored: no file to write
        elif not self.columns:
            self._append(columns, row, header=True)
        elif columns != self.columns:
            self.warning(f"Logging new keys {sorted(set(columns) - set(self.columns))}")
            self._rewrite(columns, row)
        else:
            self._append(columns, row, header=False)
        self.columns = columns

        if self.show_table:
            print("\n" + format_table(row, self.width) + "\n", flush=True)
        if self._wandb_run is not None:
            logged = {key: value for key, value in row.items() if value is not None}
            steps = logged.get("train/steps")
            steps = None if steps is None else int(steps)
            # After a resume, the rows W&B already got (past the checkpoint, logged again
            # identically) are not sent twice: W&B's steps only go forward.
            if steps is None or self._wandb_last_step is None or steps > self._wandb_last_step:
                self._wandb_run.log(logged, step=steps)
                if steps is not None:
                    self._wandb_last_step = steps
                    self._save_wandb_record()
        self._values, self._stats = {}, {}
        return row

    def _append(self, columns, row, header):
        with open(self.csv_path, "a", newline="") as file:
            writer = csv.writer(file, lineterminator="\n")
            if header:
                writer.writerow(columns)
            writer.writerow([_cell(row[key]) for key in columns])
            file.flush()
            os.fsync(file.fileno())

    def _rewrite(self, columns, row):
        # New columns change every line, so rewrite the whole file at once or not at all.
        with open(self.csv_path, newline="") as file:
            old_rows = list(csv.DictReader(file))
        text = io.StringIO()
        writer = csv.DictWriter(text, fieldnames=columns, restval="", lineterminator="\n")
        writer.writeheader()
        writer.writerows(old_rows)
        writer.writerow({key: _cell(value) for key, value in row.items()})
        atomic_write_text(self.csv_path, text.getvalue())

    def show_progress(self, steps, epoch_steps, epoch_limit, total_limit):
        if self._steps_origin is None:
            # Steps done before this Logger existed (resumed runs) do not count for the speed.
            self._steps_origin = steps - epoch_steps
        if self._bar is None:
            self._bar = tqdm.tqdm(total=epoch_limit, file=sys.stderr, leave=False,
                                  mininterval=0.5, dynamic_ncols=True, unit="step")
        done = steps - self._steps_origin
        if done > 0:
            seconds_per_step = (time.monotonic() - self._start_time) / done
            epoch_left = _duration(seconds_per_step * (epoch_limit - epoch_steps))
            total_left = _duration(seconds_per_step * (total_limit - steps))
            self._bar.set_postfix_str(f"epoch {epoch_left} total {total_left}", refresh=False)
        # A batch past the epoch's end fills the bar; beyond its total tqdm would drop the total.
        self._bar.update(min(epoch_steps, epoch_limit) - self._bar.n)

    def _close_bar(self):
        if self._bar is not None:
            self._bar.close()
            self._bar = None

    def close(self):
        self._close_bar()
        if self._wandb_run is not None:
            self._wandb_run.finish()
            self._wandb_run = None

    @staticmethod
    def log(message):
        print(_colour(message, "1;32", sys.stdout), flush=True)

    @staticmethod
    def warning(message):
        print(_colour("Warning: " + message, "33", sys.stdout), flush=True)

    @staticmethod
    def error(message):
        print(_colour("Error: " + message, "31", sys.stderr), file=sys.stderr, flush=True)


def _duration(seconds):
    return str(datetime.timedelta(seconds=max(int(seconds), 0)))
