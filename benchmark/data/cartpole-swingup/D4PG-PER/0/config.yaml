after_training: null
agent: tonic_trl.agents.D4PG(replay=tonic_trl.replays.Buffer(return_steps=5, sampler=tonic_trl.replays.PrioritizedSampler(int(1e6),
  alpha=0.6, beta=0.4)))
before_training: null
checkpoint: last
environment: tonic_trl.envs.ControlSuite("cartpole-swingup")
environment_name: cartpole-swingup
header: null
name: D4PG-PER
parallel: 1
path: null
resolved:
  agent: tonic_trl.agents.D4PG(replay=tonic_trl.replays.Buffer(return_steps=5, sampler=tonic_trl.replays.PrioritizedSampler(int(1e6),
    alpha=0.6, beta=0.4)))
  command: /work/main/.venv/bin/python -m tonic_trl.train --agent tonic_trl.agents.D4PG(replay=tonic_trl.replays.Buffer(return_steps=5,
    sampler=tonic_trl.replays.PrioritizedSampler(int(1e6), alpha=0.6, beta=0.4)))
    --environment tonic_trl.envs.ControlSuite("cartpole-swingup") --trainer tonic_trl.Trainer(steps=150000,
    epoch_steps=10000, save_steps=50000, show_progress=False) --seed 0 --name D4PG-PER
    --environment_name cartpole-swingup
  environment: tonic_trl.envs.ControlSuite("cartpole-swingup")
  environment_name: cartpole-swingup
  header: null
  name: D4PG-PER
  parallel: 1
  seed: 0
  sequential: 1
  test_environment: tonic_trl.envs.ControlSuite("cartpole-swingup")
  trainer: tonic_trl.Trainer(steps=150000, epoch_steps=10000, save_steps=50000, show_progress=False)
  versions:
    gymnasium: 1.4.0
    python: 3.11.7
    tensordict: 0.14.3
    tonic_trl: 0.1.0
    torch: 2.13.0+cpu
    torchrl: 0.14.1
seed: 0
sequential: 1
test_environment: null
trainer: tonic_trl.Trainer(steps=150000, epoch_steps=10000, save_steps=50000, show_progress=False)
