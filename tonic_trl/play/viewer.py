"""The viewers: gymnasium's human mode, PyBullet's GUI and `dm_control.viewer`."""

import sys

from tonic_trl.cli import UserError
from tonic_trl.play.player import Player
from tonic_trl.play.rendering import control_environment, env_name, is_bullet, raw_env, unrenderable


def watch(env, agent, episodes=None):
    """Shows the agent in a window: gymnasium's human mode, PyBullet's GUI or dm_control's viewer."""
    if control_environment(env) is not None:
        return view_control_suite(env, agent, episodes)
    raw = raw_env(env)
    if raw is None:
        raise unrenderable(env, "show")
    bullet = is_bullet(raw)
    # gymnasium envs in human mode draw themselves in reset() and step(); PyBullet's are drawn
    # (and paced) by render(), which must first run before the reset that opens the GUI.
    on_frame = raw.render if bullet else None
    if bullet:
        raw.unwrapped.render()  # past gymnasium's order check, which refuses a render before reset
    print(f"Showing {env_name(env)}; stop with Ctrl+C", file=sys.stderr)
    player = Player(env, agent, episodes, on_frame=on_frame)
    try:
        player.run()
    except KeyboardInterrupt:
        print(f"Stopped after {player.episodes} episodes", file=sys.stderr)
    return player


class ViewerEnvironment:
    """What `dm_control.viewer` drives (`reset`, `step`, `action_spec`, `physics`), stepping the
    tonic_trl env through a `Player`, so that actions are rescaled, the time feature is added
    and episodes are timed out as in training. A finished episode is followed by the next one
    at once, until `episodes` are done: then the viewer gets the last time step and stops."""

    def __init__(self, player):
        self.player = player
        self.environment = control_environment(player.env)

    @property
    def physics(self):
        return self.environment.physics

    def action_spec(self):
        from dm_env import specs
        spec = self.player.env.action_spec
        return specs.BoundedArray(tuple(spec.shape), "float32", spec.space.low.numpy(), spec.space.high.numpy())

    def _observation(self):
        from tensordict import is_tensor_collection
        observation = self.player.tensordict.get("observation")
        if is_tensor_collection(observation):  # a dict observation
            return {key: value.numpy() for key, value in observation.items()}
        return observation.numpy()

    def reset(self):
        import dm_env
        self.player.reset()
        return dm_env.restart(self._observation())

    def step(self, action):
        import dm_env
        done = self.player.step(action)
        reward = self.player.rewards[-1]  # kept until the next reset
        if done:
            if self.player.finished:
                print(f"{self.player.episodes} episodes played: Backspace plays one more, "
                      "closing the window exits", file=sys.stderr)
                return dm_env.termination(reward, self._observation())
            self.player.reset()
        return dm_env.transition(reward, self._observation())

    def policy(self, time_step):
        return self.player.act().numpy()


def view_control_suite(env, agent, episodes=None):
    try:
        from dm_control import viewer
    except Exception as error:
        raise UserError(f"the dm_control viewer does not load ({type(error).__name__}: {error})") from None
    player = Player(env, agent, episodes)
    environment = ViewerEnvironment(player)
    print("dm_control viewer: Space starts and pauses, Backspace restarts the episode, [ and ] switch cameras, "
          "double-click then Ctrl+drag applies a force; close the window to stop", file=sys.stderr)
    viewer.launch(environment, policy=environment.policy, title=f"tonic_trl: {env_name(env)}")
    return player


