"""Atari 2600 games (ale-py, `pip install tonic_trl[atari]`) under the DQN evaluation protocol.

`Atari("Pong")` plays "ALE/Pong-v5" with the settings of the NoFrameskip-v4 ids that CleanRL's
and SB3's Atari runs use: the emulator steps single frames (frameskip=1), actions are never
repeated at random (repeat_action_probability=0; `sticky_actions=0.25` is Machado et al. 2018's
recommended protocol instead), the minimal action set. On top, `AtariGame` applies the rules of
Mnih et al. 2015 ("Human-level control through deep RL", Methods and Extended Data Table 1):
- each action is repeated for `frame_skip=4` frames, the rewards summed, and the observation is
  the pixel-wise max of the last 2 of those frames (some sprites are drawn on alternate frames);
- an episode starts with a random number in [1, `noop_max=30`] of no-op frames;
- with `episodic_life`, a lost life ends the agent's episode (terminated) while the game goes on:
  the next reset continues the same game;
- with `fire_reset` (games whose action 1 is FIRE), a reset presses FIRE, then action 2, as the
  OpenAI baselines' wrappers that CleanRL and SB3 share do, so that games like Breakout start.
These rules need the emulator itself (its frames between agent steps, its lives), so they live in
the raw env, under the numpy core, where each worker applies them to its own game; TorchRL's
`NoopResetEnv` steps random actions rather than no-ops and `EndOfLifeTransform` writes a separate
flag that the losses would have to read. The image preprocessing above them is TorchRL's
(`envs.pixels.image_transforms`: grayscale, 84 x 84, then 4 stacked frames, `FrameStack`; Mnih et al. 2015), and
`RewardClipping(-1, 1)` clips the training rewards (Mnih et al. 2015: all positive rewards 1, all
negative -1; ALE rewards are integers, so the clamp is their sign).

A game is capped at `max_frames=108_000` emulator frames (30 minutes at 60 Hz, ALE v5's default),
reported as a truncation; `max_episode_steps=None` adds no other limit. For evaluation, build the
test env with `episodic_life=False, clip_rewards=False`: its returns are then whole-game scores.
"""

import functools

import gymnasium
import numpy as np
from torchrl.envs import RewardClipping

from tonic_trl.envs.pixels import build_images, image_transforms


class AtariGame(gymnasium.Env):
    """The DQN protocol's rules (see the module docstring) over a single-frame ALE gymnasium env
    `game` (`frameskip=1`, any wrapper of an `ale_py.AtariEnv`). Its state (`tonic_get_state`)
    is the emulator's (with its generator), this env's generator and the life bookkeeping."""

    metadata = {"render_modes": ["rgb_array"]}

    def __init__(self, game, frame_skip=4, noop_max=30, episodic_life=True, fire_reset=True):
        self.game = game
        self.frame_skip, self.noop_max = int(frame_skip), int(noop_max)
        self.episodic_life = bool(episodic_life)
        meanings = game.unwrapped.get_action_meanings()
        self.fire_reset = bool(fire_reset) and len(meanings) >= 3 and meanings[1] == "FIRE"
        self.observation_space = game.observation_space
        self.action_space = game.action_space
        self.render_mode = "rgb_array"
        # A rendered frame per agent step: the emulator's 60 Hz over the skipped frames.
        self.metadata = {"render_modes": ["rgb_array"], "render_fps": 60 / self.frame_skip}
        self.lives = 0
        self.game_over = True  # the next reset starts a new game (not only a new life)

    def _ale(self):
        return self.game.unwrapped.ale

    def step(self, action):
        """`frame_skip` frames of `action`: the summed reward, the max of the last 2 frames."""
        reward, frames = 0.0, []
        for _ in range(self.frame_skip):
            observation, frame_reward, terminated, truncated, info = self.game.step(action)
            reward += frame_reward
            frames = frames[-1:] + [observation]  # the last 2 frames (1 if the game ended on the first)
            if terminated or truncated:
                break
        observation = frames[-1] if len(frames) == 1 else np.maximum(frames[0], frames[1])
        self.game_over = terminated or truncated
        lives = self._ale().lives()
        if self.episodic_life and 0 < lives < self.lives:
            terminated = True  # a life lost: the agent's episode ends, the game goes on
        self.lives = lives
        return observation, reward, terminated, truncated, info

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        if self.game_over or not self.episodic_life or seed is not None:
            observation, info = self._new_game(seed)
        else:  # a new life: one no-op frame leaves the frame where the life was lost
            observation, _, terminated, truncated, info = self.game.step(0)
            if terminated or truncated:
                observation, info = self._new_game(None)
        if self.fire_reset:
            for action in (1, 2):
                observation, _, terminated, truncated, info = self.step(action)
                if terminated or truncated:
                    observation, info = self._new_game(None)
        self.game_over, self.lives = False, self._ale().lives()
        return observation, info

    def _new_game(self, seed):
        """A reset of the game, then [1, noop_max] no-op frames (a game that ends meanwhile restarts)."""
        observation, info = self.game.reset(seed=seed)
        for _ in range(int(self.np_random.integers(1, self.noop_max + 1)) if self.noop_max > 0 else 0):
            observation, _, terminated, truncated, info = self.game.step(0)
            if terminated or truncated:
                observation, info = self.game.reset()
        return observation, info

    def render(self):
        return self.game.render()

    def close(self):
        self.game.close()

    def tonic_get_state(self):
        """The emulator's state (its generator included), this env's generator, the lives."""
        return {"ale": self._ale().cloneState(include_rng=True).serialize(),
                "rng": self.np_random.bit_generator.state, "lives": self.lives, "game_over": self.game_over}

    def tonic_set_state(self, state):
        import ale_py
        self._ale().restoreState(ale_py.ALEState(state["ale"]))
        rng = np.random.Generator(getattr(np.random, state["rng"]["bit_generator"])())
        rng.bit_generator.state = state["rng"]
        self._np_random = rng
        self.lives, self.game_over = state["lives"], state["game_over"]


def _ale_id(game):
    """"ALE/Pong-v5" for "Pong" (or an ALE id given whole)."""
    return game if game.startswith("ALE/") else f"ALE/{game}-v5"


def _register():
    try:
        import ale_py
    except ImportError:
        raise ImportError("Atari needs ale-py: pip install 'tonic_trl[atari]' (or ale-py)") from None
    gymnasium.register_envs(ale_py)


def make_game(game, frame_skip=4, noop_max=30, episodic_life=True, fire_reset=True, sticky_actions=0.0,
              max_frames=108_000, **kwargs):
    """One raw `AtariGame` over a single-frame ALE env (see the module docstring)."""
    _register()
    name = _ale_id(game)
    try:
        env = gymnasium.make(name, frameskip=1, repeat_action_probability=float(sticky_actions),
                             full_action_space=False, max_num_frames_per_episode=int(max_frames),
                             max_episode_steps=-1, disable_env_checker=True, render_mode="rgb_array", **kwargs)
    except gymnasium.error.Error as error:
        raise ValueError(f"unknown Atari game {game!r} ({error})") from None
    return AtariGame(env, frame_skip=frame_skip, noop_max=noop_max, episodic_life=episodic_life,
                     fire_reset=fire_reset)


def Atari(game, frame_skip=4, noop_max=30, episodic_life=True, fire_reset=True, clip_rewards=True,
          sticky_actions=0.0, max_frames=108_000, size=84, grayscale=True, frames=4, max_episode_steps=None,
          terminal_timeouts=False, **kwargs):
    """An Atari game by name, e.g. `Atari("Pong")` or `Atari("ALE/Breakout-v5")`, with the DQN
    protocol (see the module docstring): uint8 observations [frames, size, size] (grayscale) or
    [3 * frames, size, size] (`grayscale=False`), Categorical actions. Other keyword arguments go
    to `gymnasium.make` (e.g. mode, difficulty)."""
    factory = functools.partial(make_game, game, frame_skip, noop_max, episodic_life, fire_reset,
                                sticky_actions, max_frames, **kwargs)
    transforms = image_transforms(size=size, grayscale=grayscale)
    if clip_rewards:
        transforms.append(RewardClipping(-1.0, 1.0))
    return build_images(factory, _ale_id(game), transforms, frames, max_episode_steps=max_episode_steps,
                        terminal_timeouts=terminal_timeouts)
