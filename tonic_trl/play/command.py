"""Watches a trained agent: `python -m tonic_trl.play --path RUN`, in a window or as a video.

The agent and the env come from the run's config.yaml (the test environment is
preferred) unless `--agent` / `--environment` override them; the `--header` code
runs first, as in train. The checkpoint's weights are loaded (`--checkpoint
last|none|N`) and the agent's test policy runs under its test exploration type.

- With a display: gymnasium renders in `render_mode="human"`, PyBullet in its
  GUI and the DeepMind Control Suite in `dm_control.viewer`. Episodes follow each
  other until the window is closed, Ctrl+C is pressed or `--episodes` are done.
- Headless: `--video out.mp4` (or `.gif`) records `--episodes` episodes (1 by
  default) offscreen. A video holds the frame after each reset and one frame
  after every step, so an episode of L steps gives L + 1 frames. MuJoCo renders
  through EGL when there is no display (OSMesa if EGL does not load).
- `--episodes N` without `--video` and without a display only plays and prints.

At the end of every episode one line gives its number, score, length, how it
ended, its min and max reward and the min and max reward over all episodes so far.
`--seed` seeds the env (and the agent's initialization) as training seeds its
test env, so the scores are reproducible.

example:
  python -m tonic_trl.play --path Pendulum-v1/TD3/0 --video td3.mp4 --episodes 3
"""

import os
import sys

from tonic_trl.cli import Parser, UserError, report
from tonic_trl.play.loading import build, load_weights
from tonic_trl.play.player import Player
from tonic_trl.play.rendering import (GL_ERROR, error_text, has_display, prepare_offscreen, quiet_renderer_cleanup,
                                      renderer_failure)
from tonic_trl.play.runs import find_checkpoint, read_run
from tonic_trl.play.video import VIDEO_FORMATS, record
from tonic_trl.play.viewer import watch


def parser():
    parser = Parser("python -m tonic_trl.play", __doc__)
    add = parser.add_argument
    add("--path", help="a run folder, holding config.yaml and checkpoints/, e.g. --path Pendulum-v1/TD3/0")
    add("--checkpoint", default="last", help="the weights to load: 'last' (default), a step, or 'none' (the "
        "untrained agent), e.g. --checkpoint 100000")
    add("--seed", type=int, default=0, help="seeds the env (as training seeds its test env) and the agent's "
        "initialization (default 0), e.g. --seed 1")
    add("--device", default="cpu", help="where the agent acts (default cpu, whatever device the run trained "
        "on; auto: CUDA when available), e.g. --device cuda")
    add("--header", help="Python code run before the agent and env are evaluated (default: the run's), "
        "e.g. --header \"import gymnasium_robotics\"")
    add("--agent", help="overrides the run's agent, a Python expression, e.g. --agent \"tonic_trl.agents.TD3()\"")
    add("--environment", "--env", help="overrides the run's (test) environment, a Python expression, "
        "e.g. --environment \"tonic_trl.envs.Gym('Pendulum-v1')\"")
    add("--episodes", type=int, help="stop after this many episodes (default with --video: 1; else until the "
        "window closes), e.g. --episodes 3")
    add("--video", help="record offscreen into this .mp4 or .gif file instead of showing a window, "
        "e.g. --video play.mp4")
    add("--fps", type=float, help="the video's frame rate (default: the env's), e.g. --fps 30")
    add("--verbose", action="store_true", help="also print the libraries' INFO lines (TorchRL's storage line, "
        "simulators' banners), e.g. --verbose")
    add("--threads", help="torch's CPU threads, at most the cores this process may use "
        "(default 1: tonic_trl/threads.py says why), e.g. --threads 2")
    return parser


def main(argv=None):
    args = parser().parse_args(argv)
    display = has_display()
    window = display and not args.video
    try:
        check_arguments(args, window)  # before anything loads torch
    except UserError as error:
        report("Error", error)
        return 2
    renderer = True
    if args.video:
        quiet_renderer_cleanup()  # kept to the end: the failed context may be freed at exit
    if not display:
        os.environ.setdefault("SDL_VIDEODRIVER", "dummy")  # pygame (classic control) draws without one
        os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
        if args.video:
            renderer = prepare_offscreen()
    try:
        import tonic_trl.envs.control_suite  # noqa: F401 (imports torchrl, hence mujoco and its MUJOCO_GL backend)
    except Exception as error:
        if os.environ.get("MUJOCO_GL"):
            report("Error", renderer_failure(error_text(error)))
            return 2
        raise
    from tonic_trl.logger import quiet_libraries
    quiet_libraries(args.verbose)  # once TorchRL's import has made its logger, whose lines it reformats
    try:
        play(args, window=window, renderer=renderer)
    except (UserError, ImportError) as error:
        report("Error", error)
        return 2
    except KeyboardInterrupt:
        print("Stopped.", file=sys.stderr)
        return 130
    return 0


def check_arguments(args, window):
    """Refuses flags that can't go together, or can't be shown without a display (`window`)."""
    if args.episodes is not None and args.episodes < 1:
        raise UserError(f"--episodes must be at least 1, not {args.episodes}")
    if args.fps is not None and not args.fps > 0:
        raise UserError(f"--fps must be positive, not {args.fps}")
    if args.video and os.path.splitext(args.video)[1].lower() not in VIDEO_FORMATS:
        raise UserError(f"--video {args.video}: the file must end in {' or '.join(VIDEO_FORMATS)}")
    if not args.video and not window and args.episodes is None:
        raise UserError("no display to show the agent in (DISPLAY is not set): record a video instead, "
                        "e.g. --video play.mp4 --episodes 3, or pass --episodes N to only print the scores")
    if args.path is None and (args.agent is None or args.environment is None):
        raise UserError("pass --path RUN_FOLDER (or both --agent and --environment)")


def play(args, window, renderer=True):
    """Everything `python -m tonic_trl.play` does after parsing and `check_arguments`; raises
    UserError on bad input."""
    from tonic_trl.threads import ThreadsError, configure
    try:  # before anything runs torch
        configure(getattr(args, "threads", None), device=args.device)
    except ThreadsError as error:
        raise UserError(str(error)) from None
    resolved, checkpoint_file = {}, None
    if args.path is not None:
        resolved = read_run(args.path)
        checkpoint_file = find_checkpoint(args.path, args.checkpoint)
    header = args.header or resolved.get("header")
    agent_text = args.agent or resolved.get("agent")
    environment_text = args.environment or resolved.get("test_environment") or resolved.get("environment")
    if agent_text is None or environment_text is None:
        missing = "agent" if agent_text is None else "environment"
        raise UserError(f"{args.path}/config.yaml names no {missing}: pass --{missing}")

    mode = "rgb_array" if args.video else ("human" if window else None)
    try:
        env, agent = build(header, agent_text, environment_text, args.seed, mode, args.device)
    except UserError as error:  # dm_control loads its renderer on import, when the env is built
        if mode == "rgb_array" and GL_ERROR.search(str(error)):
            raise UserError(renderer_failure(error, renderer)) from None
        raise
    try:
        if checkpoint_file is not None:
            load_weights(agent, env, checkpoint_file, args, resolved)
        elif args.path is not None:
            print("Playing the untrained agent (--checkpoint none)", file=sys.stderr)
        if args.video:
            record(env, agent, args.video, args.episodes or 1, args.fps, renderer)
        elif window:
            watch(env, agent, args.episodes)
        else:
            print(f"No display: playing {args.episodes} episodes without rendering "
                  "(record them with --video)", file=sys.stderr)
            Player(env, agent, args.episodes).run()
    finally:
        env.close()

