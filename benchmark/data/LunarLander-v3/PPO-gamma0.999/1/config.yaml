after_training: null
agent: tonic_trl.agents.PPO(replay=tonic_trl.replays.Segment(discount_factor=0.999,
  trace_decay=0.98))
before_training: null
checkpoint: last
environment: tonic_trl.envs.Gym("LunarLander-v3")
environment_name: LunarLander-v3
header: null
name: PPO-gamma0.999
parallel: 1
path: null
resolved:
  agent: tonic_trl.agents.PPO(replay=tonic_trl.replays.Segment(discount_factor=0.999,
    trace_decay=0.98))
  command: /work/main/.venv/bin/python -m tonic_trl.train --agent tonic_trl.agents.PPO(replay=tonic_trl.replays.Segment(discount_factor=0.999,
    trace_decay=0.98)) --environment tonic_trl.envs.Gym("LunarLander-v3") --trainer
    tonic_trl.Trainer(steps=1000000, epoch_steps=20000, save_steps=200000, show_progress=False)
    --seed 1 --name PPO-gamma0.999 --environment_name LunarLander-v3
  environment: tonic_trl.envs.Gym("LunarLander-v3")
  environment_name: LunarLander-v3
  header: null
  name: PPO-gamma0.999
  parallel: 1
  seed: 1
  sequential: 1
  test_environment: tonic_trl.envs.Gym("LunarLander-v3")
  trainer: tonic_trl.Trainer(steps=1000000, epoch_steps=20000, save_steps=200000,
    show_progress=False)
  versions:
    gymnasium: 1.4.0
    python: 3.11.7
    tensordict: 0.14.3
    tonic_trl: 0.1.0
    torch: 2.13.0+cpu
    torchrl: 0.14.1
seed: 1
sequential: 1
test_environment: null
trainer: tonic_trl.Trainer(steps=1000000, epoch_steps=20000, save_steps=200000, show_progress=False)
