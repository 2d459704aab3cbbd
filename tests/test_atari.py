"""Atari: the DQN protocol's rules against hand computations on a scripted game, then the real
ALE game through TorchRL's image stack (uint8 throughout, exact resume, batched workers)."""

import importlib.util

import gymnasium
import numpy as np
import pytest
import torch

from tonic_trl.envs.atari import AtariGame


class ScriptedGame(gymnasium.Env):
    """A single-frame 'emulator': frame t is a known 2 x 2 x 3 pattern, the reward of frame t is t,
    a life is lost at the frames in `life_losses`, the game ends at `game_end`. It records every
    action it is stepped with and every reset."""

    observation_space = gymnasium.spaces.Box(0, 255, (2, 2, 3), np.uint8)
    action_space = gymnasium.spaces.Discrete(4)

    def __init__(self, life_losses=(), game_end=10_000, meanings=("NOOP", "FIRE", "RIGHT", "LEFT")):
        self.life_losses, self.game_end, self.meanings = set(life_losses), game_end, list(meanings)
        self.actions, self.resets, self.frame, self.lives_left = [], 0, 0, 3
        self.ale = self  # (ale.lives())

    @staticmethod
    def pattern(t):
        """Alternating sprites: a max over two frames differs from either frame."""
        frame = np.zeros((2, 2, 3), np.uint8)
        frame[t % 2, 0] = 10 + t
        frame[(t + 1) % 2, 1] = 200 - t
        return frame

    def get_action_meanings(self):
        return self.meanings

    def lives(self):
        return self.lives_left

    def reset(self, seed=None, options=None):
        self.resets += 1
        self.frame, self.lives_left = 0, 3
        return self.pattern(0), {}

    def step(self, action):
        self.actions.append(int(action))
        self.frame += 1
        if self.frame in self.life_losses:
            self.lives_left -= 1
        return self.pattern(self.frame), float(self.frame), self.frame >= self.game_end, False, {}


def noops_drawn(seed, noop_max=30):
    """The no-op count a reset seeded with `seed` draws: gymnasium's seeding, by hand."""
    return int(np.random.Generator(np.random.PCG64(np.random.SeedSequence(seed))).integers(1, noop_max + 1))


def test_noop_starts_step_the_drawn_number_of_noop_frames():
    game = ScriptedGame(meanings=("NOOP", "UP", "DOWN"))  # no FIRE: no fire reset
    env = AtariGame(game, noop_max=30)
    observation, _ = env.reset(seed=5)
    count = noops_drawn(5)
    assert game.actions == [0] * count and game.resets == 1
    np.testing.assert_array_equal(observation, ScriptedGame.pattern(count))


def test_frame_skip_sums_rewards_and_max_pools_the_last_two_frames():
    game = ScriptedGame(meanings=("NOOP", "UP", "DOWN"))
    env = AtariGame(game, noop_max=30)
    env.reset(seed=1)
    start = noops_drawn(1)
    observation, reward, terminated, truncated, _ = env.step(2)
    assert game.actions[start:] == [2, 2, 2, 2]
    assert reward == sum(start + k for k in (1, 2, 3, 4))
    by_hand = np.maximum(ScriptedGame.pattern(start + 3), ScriptedGame.pattern(start + 4))
    np.testing.assert_array_equal(observation, by_hand)
    assert not (by_hand == ScriptedGame.pattern(start + 4)).all()  # the max is not the last frame
    assert not terminated and not truncated


def test_a_game_ending_mid_skip_ends_the_step_and_pools_what_it_saw():
    for end, seen in ((36, (35, 36)), (34, (34,))):  # ends on the 3rd frame of a step, on the 1st
        game = ScriptedGame(meanings=("NOOP", "UP", "DOWN"), game_end=end)
        env = AtariGame(game, noop_max=1)  # 1 no-op frame: steps cover frames 2..5, 6..9, ...
        env.reset(seed=0)
        for _ in range(8):  # frames 2..33
            env.step(1)
        observation, reward, terminated, _, _ = env.step(1)
        assert terminated and reward == sum(range(34, end + 1)) and game.frame == end
        frames = [ScriptedGame.pattern(t) for t in seen]
        np.testing.assert_array_equal(observation, np.maximum(frames[0], frames[-1]))


def test_fire_reset_presses_fire_then_action_2():
    game = ScriptedGame()
    env = AtariGame(game, noop_max=30)
    observation, _ = env.reset(seed=3)
    count = noops_drawn(3)
    assert game.actions == [0] * count + [1] * 4 + [2] * 4
    np.testing.assert_array_equal(observation, np.maximum(ScriptedGame.pattern(count + 7),
                                                          ScriptedGame.pattern(count + 8)))
    assert AtariGame(ScriptedGame(meanings=("NOOP", "UP", "FIRE")), noop_max=0).fire_reset is False


def test_a_lost_life_ends_the_episode_and_the_next_reset_continues_the_game():
    game = ScriptedGame(meanings=("NOOP", "UP", "DOWN"), life_losses={7})
    env = AtariGame(game, noop_max=1)  # frame 1 is the no-op, steps cover 2..5, 6..9
    env.reset(seed=0)
    assert not env.step(1)[2]
    assert env.step(1)[2]  # life lost at frame 7: terminated, the game not over
    observation, _ = env.reset()
    assert game.resets == 1 and game.actions[-1] == 0 and game.frame == 10  # one no-op frame, no new game
    np.testing.assert_array_equal(observation, ScriptedGame.pattern(10))
    assert not env.step(1)[2]  # the same lives count: no new loss
    plain = AtariGame(ScriptedGame(meanings=("NOOP", "UP", "DOWN"), life_losses={7}), noop_max=1,
                      episodic_life=False)
    plain.reset(seed=0)
    assert not any(plain.step(1)[2] for _ in range(3))


def test_a_game_over_resets_the_game_even_with_episodic_life():
    game = ScriptedGame(meanings=("NOOP", "UP", "DOWN"), game_end=5)
    env = AtariGame(game, noop_max=1)
    env.reset(seed=0)
    assert env.step(1)[2]
    env.reset()
    assert game.resets == 2


needs_ale = pytest.mark.skipif(importlib.util.find_spec("ale_py") is None, reason="needs ale-py (the atari extra)")


def through_file(state, folder):
    torch.save(state, folder / "state.pt")
    return torch.load(folder / "state.pt", weights_only=True)


def pong(workers):
    from tonic_trl.envs import Atari, distribute
    return Atari("Pong") if workers is None else distribute(lambda: Atari("Pong"), 1, workers)


@needs_ale
@pytest.mark.parametrize("workers", [None, 2])  # one env, and the trainer's batched form of it
def test_atari_pong_gives_uint8_stacks_of_84_by_84_and_resumes_exactly(tmp_path, workers):
    from tonic_trl.envs.state import get_state, set_state
    env = pong(workers)
    batch = tuple(env.batch_size)
    assert env.observation_spec["observation"].shape == (*batch, 4, 84, 84)
    assert env.observation_spec["observation"].dtype == torch.uint8
    env.set_seed(2)
    root = env.reset()
    assert root["observation"].dtype == torch.uint8
    frames = root["observation"]
    # a reset repeats its first frame
    assert all((frames[..., k, :, :] == frames[..., 0, :, :]).all() for k in range(4))
    generator = torch.Generator().manual_seed(0)
    for action in torch.randint(0, 6, (40, *batch), generator=generator):
        root["action"] = action
        _, root = env.step_and_maybe_reset(root)
    saved = through_file(get_state(env), tmp_path)  # (as a checkpoint: its tensors are the env's own)
    actions = torch.randint(0, 6, (60, *batch), generator=generator)

    def play(environment, continued=None):
        td = environment.reset() if continued is None else continued
        outputs = []
        for action in actions:
            td["action"] = action
            td, following = environment.step_and_maybe_reset(td)
            outputs.append(td["next"].select("observation", "reward", "done").clone())
            td = following
        return torch.stack(outputs)

    first = play(env, continued=root)  # uninterrupted
    fresh = pong(workers)  # a new env, never reset (as in a resumed run)
    set_state(fresh, saved)
    again = play(fresh)  # restored: the reset continues the saved episode, its stacks included
    assert (first == again).all()
    assert first["reward"].abs().max() <= 1  # clipped
    env.close(), fresh.close()


@needs_ale
def test_atari_workers_batch_through_distribute():
    from tonic_trl.envs import Atari, distribute
    env = distribute(lambda: Atari("Breakout"), 1, 2)
    assert env.batch_size == (2,)
    env.set_seed(0)
    root = env.reset()
    assert root["observation"].shape == (2, 4, 84, 84) and root["observation"].dtype == torch.uint8
    rollout = env.rollout(5, break_when_any_done=False)
    assert rollout["next", "observation"].shape == (2, 5, 4, 84, 84)
    env.close()


@needs_ale
def test_an_unknown_game_is_one_clear_error():
    from tonic_trl.envs import Atari
    with pytest.raises(ValueError, match="unknown Atari game 'Pongg'"):
        Atari("Pongg")
