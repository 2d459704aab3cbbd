after_training: null
agent: tonic_trl.agents.SAC(alpha='auto', replay=tonic_trl.replays.Buffer(steps_before_batches=1000),
  exploration=tonic_trl.explorations.NoActionNoise(start_steps=1000))
before_training: null
checkpoint: last
environment: tonic_trl.envs.Gym('Pendulum-v1')
environment_name: null
header: null
name: SAC-auto
parallel: 1
path: null
resolved:
  agent: tonic_trl.agents.SAC(alpha='auto', replay=tonic_trl.replays.Buffer(steps_before_batches=1000),
    exploration=tonic_trl.explorations.NoActionNoise(start_steps=1000))
  command: /work/main/.venv/bin/python -m tonic_trl.train --agent tonic_trl.agents.SAC(alpha='auto',
    replay=tonic_trl.replays.Buffer(steps_before_batches=1000), exploration=tonic_trl.explorations.NoActionNoise(start_steps=1000))
    --environment tonic_trl.envs.Gym('Pendulum-v1') --trainer tonic_trl.Trainer(steps=30000,
    epoch_steps=2000, save_steps=10000, show_progress=False) --name SAC-auto --seed
    0
  environment: tonic_trl.envs.Gym('Pendulum-v1')
  environment_name: Pendulum-v1
  header: null
  name: SAC-auto
  parallel: 1
  seed: 0
  sequential: 1
  test_environment: tonic_trl.envs.Gym('Pendulum-v1')
  trainer: tonic_trl.Trainer(steps=30000, epoch_steps=2000, save_steps=10000, show_progress=False)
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
trainer: tonic_trl.Trainer(steps=30000, epoch_steps=2000, save_steps=10000, show_progress=False)
