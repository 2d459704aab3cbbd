"""Every code block of README.md runs as written, and says what the README says (issue 31).

Each ```bash or ```python block follows a marker line `<!-- ci:GROUP[/STEP] [FLAG ...] -->`.
The blocks of one GROUP run in README order in one fresh temporary folder (a later block uses an
earlier one's output: plot, play and resume after the main job); each group starts from an empty
folder holding only a link to the repository's `.venv`, as a clone's root does; two groups run
at a time. Bash blocks run through `bash -e` (the block fails at its first failing command),
python blocks through `.venv/bin/python -c`, as typed into the interpreter, with the repository
first on PYTHONPATH. Budgets are shortened by one mechanism:
TONIC_TRL_MAX_STEPS (see `tonic_trl.trainer.steps_cap`), which every Trainer honours and the
plain-TorchRL block reads itself; the text is never edited, except for the Ray block's cluster
placeholders (see `test_readme_ray_block`). Each block is checked by its exit code and by a claim
below (CLAIMS: a file exists, a key is printed, a score lies in its env's range); a python
block's claim may add lines that run after it, in its namespace.

Not run: `setup` (it builds the venv these run in) and `test` (the suite itself); blocks flagged
`gpu` without CUDA; blocks flagged `interactive` (they open a window and wait for the user).
"""

import concurrent.futures
import csv
import dataclasses
import os
import re
import shutil
import signal
import socket
import subprocess
import tempfile
import textwrap
import threading
import time
from pathlib import Path

import pytest

from tonic_trl.logger import QUIET_VARIABLE
from tonic_trl.trainer import STEPS_CAP_VARIABLE

ROOT = Path(__file__).resolve().parent.parent
README = ROOT / "README.md"
VENV_PYTHON = ROOT / ".venv" / "bin" / "python"
# Inside the 1,000-step warm-ups of the README's off-policy runs: they collect, test, log and save
# without updating (updates cost the most CPU time, and the README's learning claims are the
# benchmarks'); PPO's 4,096-step segments run whole and update once.
CAP = 500
NOT_RUN = {"setup", "test"}
FLAGS = {"gpu", "interactive"}
MARKER = re.compile(r"<!-- ci:(?P<name>[\w.-]+(?:/[\w.-]+)?)(?P<flags>(?: [\w-]+)*) -->")
BLOCK_TIMEOUT = 600
PENDULUM_SCORES = (-16.3 * 200, 0.0)  # the reward is -(θ² + 0.1 θ'² + 0.001 u²) >= -16.3, 200 steps
CARTPOLE_SCORES = (1.0, 500.0)


@dataclasses.dataclass
class Block:
    name: str  # GROUP or GROUP/STEP
    flags: frozenset
    language: str
    text: str
    line: int  # of the opening fence, 1-based

    @property
    def group(self):
        return self.name.split("/")[0] if self.name else None


def readme_blocks(text=None):
    """Every fenced block of the README, with its marker (None if it has none)."""
    lines = (README.read_text() if text is None else text).splitlines()
    blocks, index, marker = [], 0, None
    while index < len(lines):
        line = lines[index]
        match = MARKER.fullmatch(line.strip())
        if match:
            marker = match
        elif line.startswith("```"):
            language, start, body = line[3:].strip(), index + 1, []
            index += 1
            while not lines[index].startswith("```"):
                body.append(lines[index])
                index += 1
            name = marker["name"] if marker else None
            flags = frozenset(marker["flags"].split()) if marker else frozenset()
            blocks.append(Block(name, flags, language, "\n".join(body) + "\n", start))
            marker = None
        elif line.strip():
            marker = None  # a marker belongs to the fence right after it
        index += 1
    return blocks


def runnable(blocks):
    return [block for block in blocks if block.language in ("bash", "python")]


# ---------------------------------------------------------------------------- the claims

@dataclasses.dataclass
class Claim:
    check: object = None  # check(run): asserts on the folder and the output
    after: str = ""  # python code run after a python block, in its namespace


@dataclasses.dataclass
class Run:
    block: Block
    folder: Path
    returncode: int
    output: str  # stdout and stderr
    seconds: float


def rows(path):
    with open(path, newline="") as file:
        return list(csv.DictReader(file))


def column(path, key):
    return [float(row[key]) for row in rows(path)]


def in_range(values, bounds):
    return all(bounds[0] <= value <= bounds[1] for value in values)


def steps_at_cap(batch):
    """Where a capped fresh run stops: the first batch boundary at or past the cap."""
    return -(-CAP // batch) * batch


def check_main(run):
    folder = run.folder / "Pendulum-v1" / "TD3" / "0"
    assert {"config.yaml", "log.csv"} <= {path.name for path in folder.iterdir()}
    assert (folder / "checkpoints" / f"step_{CAP}.pt").is_file()  # TD3 collects 50 steps per batch
    log = folder / "log.csv"
    assert column(log, "train/steps") == [CAP]
    assert in_range(column(log, "test/episode_score/mean"), PENDULUM_SCORES)
    assert "episode score" in run.output  # Tonic's table


def check_plot(run):
    for name in ("Pendulum-v1.pdf", "Pendulum-v1.png"):
        assert (run.folder / name).stat().st_size > 0, name


def check_resume(run):
    folder = run.folder / "Pendulum-v1" / "TD3" / "0"
    assert "Resuming" in run.output
    assert column(folder / "log.csv", "train/steps") == [CAP, 2 * CAP]  # appended to, N more steps
    assert (folder / "checkpoints" / f"step_{2 * CAP}.pt").is_file()


def check_video(run):
    assert (run.folder / "pendulum.mp4").stat().st_size > 0
    scores = [float(value) for value in re.findall(r"^Episode \d+: score (-?[\d.]+)", run.output, re.M)]
    assert len(scores) == 3 and in_range(scores, PENDULUM_SCORES), run.output  # one line per episode


def check_summary(run):
    assert re.search(r"^\|.*TD3.*\|$", run.output, re.M), run.output  # the markdown table's TD3 row
    assert list(run.folder.glob("*_summary.csv")), sorted(path.name for path in run.folder.iterdir())


def check_td3_30k(run):
    log = run.folder / "Pendulum-v1" / "TD3-30k" / "0" / "log.csv"
    assert column(log, "train/steps") == [CAP] and in_range(column(log, "test/episode_score/mean"), PENDULUM_SCORES)
    assert len(rows(run.folder / "Pendulum-v1" / "TD3" / "0" / "log.csv")) == 2  # the main job's run, untouched


def check_wandb(run):
    folder = run.folder / "Hopper-v5" / "PPO" / "0"
    assert column(folder / "log.csv", "train/steps") == [4096]  # one whole segment: the batch past the cap
    assert (folder / "wandb.yaml").is_file() and list((folder / "wandb").glob("offline-run-*"))


def check_devices(run):
    log = run.folder / "HalfCheetah-v5" / "SAC" / "0" / "log.csv"
    assert column(log, "train/steps") == [CAP]
    assert "cuda" in (log.parent / "config.yaml").read_text()


def seeds(text):
    """The seeds of a sweep's `--seeds 0-N`."""
    return range(int(re.search(r"--seeds 0-(\d+)", text)[1]) + 1)


def check_sweep(run):
    for agent in ("TD3", "SAC"):
        for seed in seeds(run.block.text):
            log = run.folder / "runs" / "Pendulum-v1" / agent / str(seed) / "log.csv"
            assert column(log, "train/steps") == [CAP], log
            assert in_range(column(log, "test/episode_score/mean"), PENDULUM_SCORES)


def check_dict_cli(run):
    folder = run.folder / "PointMaze_UMazeDense-v3" / "SAC" / "0"
    # The dense reward is exp(-distance to the goal), in (0, 1], for at most 300 steps.
    assert in_range(column(folder / "log.csv", "test/episode_score/mean"), (0.0, 300.0))
    assert "observation_keys" in (folder / "config.yaml").read_text()


def check_discrete(run):
    for agent, batch in (("PPO", 4096), ("DQN", 1)):
        log = run.folder / "CartPole-v1" / agent / "0" / "log.csv"
        assert column(log, "train/steps") == [steps_at_cap(batch)], log
        assert in_range(column(log, "test/episode_score/mean"), CARTPOLE_SCORES)
    log = run.folder / "Pendulum-v1" / "DecQN" / "0" / "log.csv"
    assert in_range(column(log, "test/episode_score/mean"), PENDULUM_SCORES)


def check_atari(run):
    log = run.folder / "ALE" / "Breakout-v5" / "PPO-1x8" / "0" / "log.csv"  # 8 sequential workers
    assert column(log, "train/steps") == [steps_at_cap(128 * 8)], log  # 128 steps of 8 workers per batch
    assert in_range(column(log, "test/episode_score/mean"), (0, 864))  # Breakout's scores


def check_drqv2(run):
    log = run.folder / "cartpole-swingup" / "DrQv2" / "0" / "log.csv"
    assert column(log, "train/steps") == [CAP], log
    assert in_range(column(log, "test/episode_score/mean"), (0.0, 1000.0))  # 500 steps of 2 rewards in [0, 1]


CLAIMS = {
    "main": Claim(check_main),
    "main/plot": Claim(check_plot),
    "main/resume": Claim(check_resume),
    "main/watch": Claim(),  # interactive
    "main/play": Claim(),  # interactive
    "main/video": Claim(check_video),
    "main/summary": Claim(check_summary),
    "main/td3-30k": Claim(check_td3_30k),
    "wandb": Claim(check_wandb),
    "devices": Claim(check_devices),
    "sweep": Claim(check_sweep),
    "ray": Claim(),  # test_readme_ray_block checks it
    "environments": Claim(after="""
        assert env.batch_size == (8,)  # "batch [8]"
        assert env.reset()["observation"].shape == (8, 11)  # Hopper's observation, per worker
    """),
    "wrap": Claim(after="""
        names = [type(transform).__name__ for transform in env.transform]
        assert "Timeouts" in names and "ActionRescale" in names, names
        assert env.max_episode_steps == 1000  # dm_control's walker: 1,000 steps of 25 ms
    """),
    "transforms": Claim(after="""
        assert type(env.transform[-1]).__name__ == "ObservationNorm"  # appended: after ours
        wrapped = wrap(TransformedEnv(GymEnv("Hopper-v5"), RewardScaling(loc=0.0, scale=0.1)))
        assert type(wrapped.transform[0]).__name__ == "RewardScaling"  # given to wrap: before ours
    """),
    "dict": Claim(after="""
        observation = walker.reset()["observation"]
        assert list(observation.keys()) == ["orientations", "height", "velocity", "time_feature"]
        assert [observation[key].shape[-1] for key in observation.keys()] == [14, 1, 9, 1]
        assert walkers.batch_size == (4,)
        assert list(torchrl_maze.reset()["observation"].keys()) == ["observation", "desired_goal"]
    """),
    "dict-cli": Claim(check_dict_cli),
    "hooks": Claim(after="""
        assert trainer.hooks["epoch_end"][0](trainer) == {"custom/steps_k": 0.0}
        assert len(trainer.hooks["after_collect"]) == 1
    """),
    "discrete": Claim(check_discrete),
    "atari": Claim(check_atari),
    "drqv2": Claim(check_drqv2),
    "torchrl": Claim(after="""
        assert len(replay) == frames == CAP  # every collected frame (all in the uniform warm-up)
        losses = loss(replay.sample())  # the loss of TorchRL's modules, on the block's replay
        assert torch.isfinite(losses["loss_actor"]) and torch.isfinite(losses["loss_qvalue"])
    """),
}


# ---------------------------------------------------------------------------- running

def block_environment(**extra):
    """This environment, without what a main() of another test left here, plus the cap."""
    environment = {key: value for key, value in os.environ.items()
                   if key not in ("RL_LOGGING_LEVEL", QUIET_VARIABLE, "DISPLAY", "WAYLAND_DISPLAY")}
    environment["PYTHONPATH"] = os.pathsep.join([str(ROOT), *filter(None, [os.environ.get("PYTHONPATH")])])
    environment[STEPS_CAP_VARIABLE] = str(CAP)
    environment.setdefault("OMP_NUM_THREADS", "1")
    return environment | extra


def fresh_folder(tmp_path, name):
    folder = tmp_path / name.replace("/", "-")
    folder.mkdir()
    (folder / ".venv").symlink_to(ROOT / ".venv")  # `.venv/bin/python` as in a clone's root
    return folder


def run_block(block, folder):
    text, claim = block.text, CLAIMS[block.name]
    if block.language == "python":  # as typed into the interpreter: spawned env workers re-run no script
        command = [str(VENV_PYTHON), "-c", text + f"\nCAP = {CAP}\n" + textwrap.dedent(claim.after)]
    else:  # a file: a command that reads stdin must not read the rest of the block
        script = folder / f".block-{block.line}.sh"
        script.write_text(text)
        command = ["bash", "-e", script.name]
    start = time.monotonic()
    with open(folder / f".block-{block.line}.out", "w+") as out:
        process = subprocess.Popen(command, cwd=folder, env=block_environment(), stdin=subprocess.DEVNULL,
                                   stdout=out, stderr=subprocess.STDOUT)
        timer = threading.Timer(BLOCK_TIMEOUT, process.kill)
        timer.start()
        try:  # wait4: the block's own CPU time (its processes', which it waited for), beside other groups'
            _, status, usage = os.wait4(process.pid, 0)
        finally:
            timer.cancel()
        process.returncode = os.waitstatus_to_exitcode(status)
        out.seek(0)
        run = Run(block, folder, process.returncode, out.read(), time.monotonic() - start)
    where = (f"README.md line {block.line} (ci:{block.name}), exit {run.returncode} after {run.seconds:.0f} s "
             f"({usage.ru_utime + usage.ru_stime:.0f} s of CPU)")
    print(where)
    assert run.returncode == 0, f"{where}:\n{run.output[-4000:]}"
    if claim.check is not None:
        try:
            claim.check(run)
        except AssertionError as error:
            raise AssertionError(f"{where}: its claim failed: {error}\n{run.output[-3000:]}") from None
    return run


def skip_reason(block):
    if block.group in NOT_RUN:
        return "not rerun"
    if "interactive" in block.flags:
        return "interactive: opens a window"
    if "gpu" in block.flags:
        import torch
        if not torch.cuda.is_available():
            return "needs a GPU"
    return None


def groups():
    """The groups to run, in README order, Ray's last (the slowest; its own test)."""
    names = []
    for block in runnable(readme_blocks()):
        if block.name and block.group not in names and block.group not in NOT_RUN | {"ray"}:
            names.append(block.group)
    return names


# ---------------------------------------------------------------------------- the tests

def test_every_block_is_marked_and_has_a_claim():
    blocks = readme_blocks()
    unmarked = [block.line for block in runnable(blocks) if block.name is None]
    assert not unmarked, f"README blocks without a <!-- ci:... --> marker, at lines {unmarked}"
    names = [block.name for block in runnable(blocks)]
    assert len(names) == len(set(names)), "two blocks share a ci: name"
    assert set(names) - NOT_RUN == set(CLAIMS), "a block without a claim, or a claim without a block"
    for block in runnable(blocks):
        assert block.flags <= FLAGS, f"line {block.line}: unknown flags {block.flags - FLAGS}"
    # A text block must not hide a command that nothing runs.
    for block in blocks:
        if block.language not in ("bash", "python"):
            assert not re.search(r"^\s*(\.venv/bin/)?python3? -m ", block.text, re.M), f"line {block.line}"


def test_blocks_call_the_venv_and_import_what_they_use():
    for block in runnable(readme_blocks()):
        if block.group == "setup":
            continue
        if block.language == "bash":
            # Every command is the venv's python or ray (neither is on PATH without the venv);
            # indented lines continue the one before.
            for line in block.text.replace("\\\n", " ").splitlines():
                for command in re.split(r"&&|\|\||;|\|", line.split("#")[0]):
                    assert not command.strip() or command.split()[0].startswith(".venv/bin/"), (
                        f"README.md line {block.line}: {command.split()[0]!r} is not from .venv/bin: {line}")
        else:  # a python block runs on its own: every name it uses is imported or defined in it
            import ast
            import builtins
            tree = ast.parse(block.text)
            defined = set(dir(builtins))
            for node in ast.walk(tree):
                if isinstance(node, (ast.Import, ast.ImportFrom)):
                    defined |= {(alias.asname or alias.name).split(".")[0] for alias in node.names}
                elif isinstance(node, ast.Name) and isinstance(node.ctx, ast.Store):
                    defined.add(node.id)
                elif isinstance(node, ast.arg):
                    defined.add(node.arg)
            used = {node.id for node in ast.walk(tree) if isinstance(node, ast.Name) and isinstance(node.ctx, ast.Load)}
            assert used <= defined, f"README.md line {block.line}: {sorted(used - defined)} not imported"


def test_the_marker_parser_reads_groups_flags_and_unmarked_blocks():
    text = textwrap.dedent("""\
        <!-- ci:main -->
        ```bash
        echo one
        ```
        text
        <!-- ci:main/play interactive -->
        ```bash
        echo two
        ```
        <!-- ci:stray -->
        a paragraph between the marker and the block

        ```python
        x = 1
        ```
        """)
    blocks = readme_blocks(text)
    assert [(block.name, block.group, block.flags, block.line) for block in blocks] == [
        ("main", "main", frozenset(), 2), ("main/play", "main", {"interactive"}, 7), (None, None, frozenset(), 13)]
    assert blocks[0].text == "echo one\n" and blocks[2].language == "python"


def test_the_steps_cap_moves_the_budget_inside_it(monkeypatch):
    from tonic_trl import Trainer
    from tonic_trl.trainer import steps_cap
    monkeypatch.delenv(STEPS_CAP_VARIABLE, raising=False)
    trainer = Trainer(steps=12000, epoch_steps=2000, save_steps=6000)
    assert steps_cap() is None and (trainer.max_steps, trainer.epoch_steps, trainer.save_steps) == (12000, 2000, 6000)
    monkeypatch.setenv(STEPS_CAP_VARIABLE, "500")
    trainer = Trainer(steps=12000, epoch_steps=2000, save_steps=6000)
    assert (trainer.max_steps, trainer.epoch_steps, trainer.save_steps) == (500, 500, 500)
    assert Trainer(steps=300, epoch_steps=100).max_steps == 300  # a shorter run keeps its own budget
    for text in ("0", "-5", "1e3", "many"):
        monkeypatch.setenv(STEPS_CAP_VARIABLE, text)
        with pytest.raises(ValueError, match=f"{STEPS_CAP_VARIABLE}='{re.escape(text)}': give a positive"):
            Trainer()


def run_group(group, folder):
    """The group's blocks, in README order, in one fresh folder; the number run."""
    ran = 0
    for block in runnable(readme_blocks()):
        if block.group == group and skip_reason(block) is None:
            run_block(block, folder)
            ran += 1
    return ran


@pytest.fixture(scope="module")
def group_runs(request, tmp_path_factory):
    """Every selected group, started at once on as many cores as there are (two at a time on
    CI's two), in README order: {group: future of run_group}."""
    selected = [item.callspec.params["group"] for item in request.session.items
                if getattr(item, "originalname", None) == "test_readme_group"]
    workers = max(1, min(2, len(os.sched_getaffinity(0))))
    with concurrent.futures.ThreadPoolExecutor(max_workers=workers) as pool:
        futures = {group: pool.submit(run_group, group, fresh_folder(tmp_path_factory.mktemp("readme"), group))
                   for group in selected}
        yield futures
        for future in futures.values():
            future.cancel()


@pytest.mark.timeout(3 * BLOCK_TIMEOUT)  # waits for its group, which runs beside another
@pytest.mark.parametrize("group", groups())
def test_readme_group(group, group_runs):
    if not group_runs[group].result():
        blocks = [block for block in runnable(readme_blocks()) if block.group == group]
        pytest.skip(f"ci:{group}: {skip_reason(blocks[0])}")


# ---------------------------------------------------------------------------- Ray

def free_port():
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def stop_session(leader):
    """Ends every process of the session `ray start` ran in (its head's GCS, raylet, workers and
    agents), and nothing else: `ray stop` would end every Ray process on the machine."""
    for sig, wait in ((signal.SIGTERM, 10), (signal.SIGKILL, 10)):
        members = [pid for pid in map(int, filter(str.isdigit, os.listdir("/proc"))) if _session(pid) == leader]
        if not members:
            return
        for pid in members:
            try:
                os.kill(pid, sig)
            except ProcessLookupError:
                pass
        deadline = time.monotonic() + wait
        while time.monotonic() < deadline and any(_session(pid) == leader for pid in members):
            time.sleep(0.2)


def _session(pid):
    try:
        return os.getsid(pid)
    except (ProcessLookupError, PermissionError):
        return None


@pytest.mark.timeout(2 * BLOCK_TIMEOUT)
def test_readme_ray_block(tmp_path):
    """The Ray block as pip's Ray (2.61) runs it: the auth token, `ray start --head` and the
    sweep against it, on this machine. Placeholders are filled in: HEAD_IP is 127.0.0.1, the
    port a free one, /shared/runs a temporary folder; the line for the other machines is left
    out; HOME is a temporary folder (the token goes to ~/.ray/auth_token); `ray start` gets a
    temporary --temp-dir (Ray's sockets). The block's runs are checked as the sweep's are."""
    pytest.importorskip("ray", reason="the ray extra is not installed")
    (block,) = [block for block in runnable(readme_blocks()) if block.group == "ray"]
    port, home = free_port(), Path(tempfile.mkdtemp(prefix="rayhome", dir="/tmp"))  # short: socket paths
    runs = tmp_path / "runs"
    lines = []
    for line in block.text.splitlines():
        if "--address=HEAD_IP" in line:
            continue  # another machine's
        for old, new in (("--port=6379", f"--port={port} --temp-dir={home / 'ray'}"),
                         ("HEAD_IP:6379", f"127.0.0.1:{port}"), ("/shared/runs", str(runs))):
            line = line.replace(old, new)
        lines.append(line)
    text = "\n".join(lines) + "\n"
    assert "get-auth-token --generate" in text and f"ray start --head --port={port}" in text
    assert f"--backend ray --address 127.0.0.1:{port}" in text and str(runs) in text
    folder = fresh_folder(tmp_path, "ray")
    script = folder / "ray.sh"
    script.write_text(text)
    start = time.monotonic()
    # Its own session, which the processes `ray start` leaves running inherit: the test ends those.
    # The output goes to a file: those processes may hold on to the block's stdout.
    with open(folder / "ray.out", "w") as out:
        block_process = subprocess.Popen(["bash", "-e", script.name], cwd=folder, env=block_environment(HOME=str(home)),
                                         stdin=subprocess.DEVNULL, stdout=out, stderr=subprocess.STDOUT,
                                         start_new_session=True)
    try:
        block_process.wait(timeout=BLOCK_TIMEOUT)
        seconds = time.monotonic() - start
        output = (folder / "ray.out").read_text()
        assert block_process.returncode == 0, (
            f"README.md line {block.line}, exit {block_process.returncode}:\n{output[-4000:]}")
        assert (home / ".ray" / "auth_token").is_file()
        for seed in seeds(text):
            log = runs / "Hopper-v5" / "PPO" / str(seed) / "log.csv"
            assert column(log, "train/steps") == [4096], log  # one whole segment: the batch past the cap
        assert f"{len(seeds(text))} new; Ray at 127.0.0.1:{port}" in output, output[-3000:]
        print(f"the Ray block ran in {seconds:.0f} s")
    finally:
        if block_process.poll() is None:
            block_process.kill()
            block_process.wait()
        stop_session(block_process.pid)
        shutil.rmtree(home, ignore_errors=True)
