"""Watches a trained agent: `python -m tonic_trl.play --path RUN`, in a window or as a video
(`command` says how). By concern: `runs` finds the run and its checkpoint, `loading` builds
the agent and the env and loads the weights, `player` steps them, `rendering` reaches the
simulator under the env and draws its frames, `video` writes them, `viewer` shows them.

Importing it is cheap: torch and TorchRL load when a function needs them.
"""

from tonic_trl.play.command import check_arguments, main, parser, play
from tonic_trl.play.loading import build, load_weights, single_env, state_differences
from tonic_trl.play.player import Player
from tonic_trl.play.rendering import (RENDERER_ADVICE, _backend_works, control_environment, default_fps, env_name,
                                      has_display, is_bullet, is_control_suite, prepare_offscreen,
                                      quiet_renderer_cleanup, raw_env, render_frame, renderer_failure,
                                      set_render_mode)
from tonic_trl.play.runs import find_checkpoint, read_run, run_folders
from tonic_trl.play.video import VIDEO_FORMATS, VideoWriter, record
from tonic_trl.play.viewer import ViewerEnvironment, view_control_suite, watch

__all__ = ["main", "parser", "play", "check_arguments", "build", "load_weights", "single_env",
           "state_differences", "Player", "RENDERER_ADVICE", "control_environment", "default_fps", "env_name",
           "has_display", "is_bullet", "is_control_suite", "prepare_offscreen", "quiet_renderer_cleanup",
           "raw_env", "render_frame", "renderer_failure", "set_render_mode", "find_checkpoint", "read_run",
           "run_folders", "VIDEO_FORMATS", "VideoWriter", "record", "ViewerEnvironment", "view_control_suite",
           "watch"]
