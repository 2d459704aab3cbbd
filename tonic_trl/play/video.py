"""Video writing: episodes recorded offscreen into an .mp4 or a .gif."""

import os
import sys

from tonic_trl.cli import UserError
from tonic_trl.play.player import Player
from tonic_trl.play.rendering import (control_environment, default_fps, env_name, error_text, raw_env,
                                      render_frame, renderer_failure, unrenderable)

VIDEO_FORMATS = (".mp4", ".gif")


class VideoWriter:
    """Frames into an .mp4 (imageio-ffmpeg, H.264) or a .gif (Pillow), opened at the first frame."""

    def __init__(self, path, fps):
        try:
            import imageio.v2  # noqa: F401
            if path.lower().endswith(".mp4"):
                import imageio_ffmpeg  # noqa: F401
        except ImportError as error:
            raise UserError(f"writing videos needs imageio and imageio-ffmpeg: "
                            f"pip install imageio imageio-ffmpeg ({error})") from None
        self.path, self.fps = path, fps
        self.gif = path.lower().endswith(".gif")
        # GIF delays are in hundredths of a second, and players slow down delays under 20 ms.
        self.frame_milliseconds = max(20, 10 * round(100 / fps)) if self.gif else 1000 / fps
        self.fps_written = 1000 / self.frame_milliseconds
        self.frames, self.writer = 0, None

    def append(self, frame):
        import imageio.v2 as imageio
        if self.writer is None:
            folder = os.path.dirname(os.path.abspath(self.path))
            os.makedirs(folder, exist_ok=True)
            if self.gif:
                self.writer = imageio.get_writer(self.path, mode="I", duration=self.frame_milliseconds, loop=0)
            else:  # a block size of 2 keeps any even frame size as it is
                self.writer = imageio.get_writer(self.path, format="FFMPEG", mode="I", fps=self.fps,
                                                 codec="libx264", pixelformat="yuv420p",
                                                 macro_block_size=2, ffmpeg_log_level="error")
        self.writer.append_data(frame)
        self.frames += 1

    def close(self):
        if self.writer is not None:
            self.writer.close()
            self.writer = None


def record(env, agent, path, episodes, fps=None, renderer=True):
    """Plays `episodes` episodes and writes their frames (after each reset and step) to `path`."""
    raw = raw_env(env)
    if raw is None and control_environment(env) is None:
        raise unrenderable(env, "record")
    mujoco = control_environment(env) is not None or "mujoco" in type(raw.unwrapped).__module__
    fps = fps or default_fps(env)
    writer = VideoWriter(path, fps)

    def on_frame():
        try:
            frame = render_frame(env)
        except UserError:
            raise
        except Exception as error:
            if mujoco or not renderer:
                raise UserError(renderer_failure(error_text(error), renderer)) from None
            message = " ".join(str(error).split())
            raise UserError(f"could not render {env_name(env)} ({type(error).__name__}: {message})") from None
        writer.append(frame)

    player = Player(env, agent, episodes, on_frame=on_frame)
    try:
        player.run()
    except KeyboardInterrupt:
        writer.close()
        if writer.frames:
            print(f"Interrupted: {path} holds the {writer.frames} frames recorded so far", file=sys.stderr)
        raise
    except BaseException:
        writer.close()
        if writer.frames and os.path.exists(path):
            os.remove(path)  # a half-written video after an error would only mislead
        raise
    writer.close()
    mean = sum(player.scores) / len(player.scores)
    print(f"Wrote {path}: {player.episodes} episodes (mean score {mean:.3f}), {writer.frames} frames "
          f"at {writer.fps_written:g} fps")
    return player

