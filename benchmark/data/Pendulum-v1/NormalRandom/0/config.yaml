after_training: null
agent: tonic_trl.agents.NormalRandom()
before_training: null
checkpoint: last
environment: tonic_trl.envs.Gym("Pendulum-v1")
environment_name: Pendulum-v1
header: null
name: NormalRandom
parallel: 1
path: null
resolved:
  agent: tonic_trl.agents.NormalRandom()
  command: /tmp/venv/bin/python -m tonic_trl.train --agent tonic_trl.agents.NormalRandom()
    --environment tonic_trl.envs.Gym("Pendulum-v1") --trainer tonic_trl.Trainer(steps=30000,
    epoch_steps=2000, save_steps=30000, show_progress=False) --seed 0 --name NormalRandom
    --environment_name Pendulum-v1
  environment: tonic_trl.envs.Gym("Pendulum-v1")
  environment_name: Pendulum-v1
  header: null
  name: NormalRandom
  parallel: 1
  seed: 0
  sequential: 1
  test_environment: tonic_trl.envs.Gym("Pendulum-v1")
  trainer: tonic_trl.Trainer(steps=30000, epoch_steps=2000, save_steps=30000, show_progress=False)
  versions:
    gymnasium: 1.4.0
    python: 3.11.7
    tensordict: 0.14.3
    tonic_trl: 0.1.0
    tonic_trl_commit: 386a38f35553613a5bb42f7e9ebdec490c0c655e
    torch: 2.13.0+cpu
    torchrl: 0.14.1
seed: 0
sequential: 1
test_environment: null
trainer: tonic_trl.Trainer(steps=30000, epoch_steps=2000, save_steps=30000, show_progress=False)
