"""The player: the agent's test policy in a single env, one step at a time, with a line at
every episode's end."""

import math
import sys

from tonic_trl.cli import UserError


class Player:
    """Runs the agent's test policy in a single env, one step at a time, and prints a line at
    every episode end. `on_frame` is called after each reset and each step (to render)."""

    def __init__(self, env, agent, episodes=None, on_frame=None, output=None):
        from tonic_trl.devices import OnDevice
        self.env, self.agent = env, agent
        self.policy = OnDevice(agent.test_policy, getattr(agent, "device", None) or "cpu")
        self.limit, self.on_frame = episodes, on_frame
        self.output = output or sys.stdout
        timeouts = getattr(env, "timeouts", None)  # the Timeouts transform of a tonic_trl env
        self.max_episode_steps = timeouts.max_episode_steps if timeouts is not None else None
        self.terminal_timeouts = timeouts.terminal if timeouts is not None else False
        self.episodes = 0
        self.scores, self.lengths = [], []
        self.global_min, self.global_max = math.inf, -math.inf
        self.tensordict, self.rewards = None, []

    @property
    def finished(self):
        return self.limit is not None and self.episodes >= self.limit

    def reset(self):
        self.tensordict = self.env.reset()
        self.rewards = []
        if self.on_frame is not None:
            self.on_frame()
        return self.tensordict

    def act(self):
        """The test policy's action for the current observation."""
        import torch
        from torchrl.envs.utils import set_exploration_type
        with set_exploration_type(self.agent.test_exploration), torch.no_grad():
            self.tensordict.update(self.policy(self.tensordict))
        action = self.tensordict.get("action")
        if not torch.isfinite(action).all():
            raise UserError(f"the agent's test policy gave a non-finite action after "
                             f"{len(self.rewards)} steps of episode {self.episodes + 1}")
        return action

    def step(self, action=None):
        """Steps the env (with `action`, else the one from `act`); True when the episode ends."""
        import torch
        if action is not None:
            action = torch.as_tensor(action, dtype=self.env.action_spec.dtype).reshape(self.env.action_spec.shape)
            self.tensordict.set("action", action)
        try:
            tensordict = self.env.step(self.tensordict)
        except FloatingPointError as error:
            raise UserError(str(error)) from None
        following = tensordict.get("next")
        self.rewards.append(float(following.get("reward").item()))
        self.tensordict = self.env.step_mdp(tensordict)
        if self.on_frame is not None:
            self.on_frame()
        if following.get("done").item():
            self.end_episode(bool(following.get("terminated").item()))
            return True
        return False

    def end_episode(self, terminated):
        self.episodes += 1
        length, score = len(self.rewards), sum(self.rewards)
        low, high = min(self.rewards), max(self.rewards)
        self.global_min, self.global_max = min(self.global_min, low), max(self.global_max, high)
        self.scores.append(score)
        self.lengths.append(length)
        if terminated:
            ending = "timed out (terminal)" if self.terminal_timeouts and self._timed_out(length) else "terminated"
        else:
            ending = "timed out" if self._timed_out(length) else "truncated"
        print(f"Episode {self.episodes}: score {score:.3f}, length {length}, {ending}, "
              f"reward min {low:.3f} max {high:.3f}, "
              f"global min {self.global_min:.3f} max {self.global_max:.3f}", file=self.output, flush=True)

    def _timed_out(self, length):
        return self.max_episode_steps is not None and length >= self.max_episode_steps

    def run(self):
        """Plays episodes until the limit is reached (forever without one)."""
        while not self.finished:
            self.reset()
            while not self.step(self.act()):
                pass
        return self.scores

