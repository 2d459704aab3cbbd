after_training: null
agent: tonic_trl.agents.A2C()
before_training: null
checkpoint: last
environment: tonic_trl.envs.Gym('InvertedPendulum-v5')
environment_name: null
header: null
name: null
parallel: 1
path: null
resolved:
  agent: tonic_trl.agents.A2C()
  command: /tmp/venv/bin/python -m tonic_trl.train --agent tonic_trl.agents.A2C()
    --environment tonic_trl.envs.Gym('InvertedPendulum-v5') --trainer tonic_trl.Trainer(steps=300000,
    epoch_steps=20000, save_steps=300000, show_progress=False) --seed 1
  environment: tonic_trl.envs.Gym('InvertedPendulum-v5')
  environment_name: InvertedPendulum-v5
  header: null
  name: A2C
  parallel: 1
  seed: 1
  sequential: 1
  test_environment: tonic_trl.envs.Gym('InvertedPendulum-v5')
  trainer: tonic_trl.Trainer(steps=300000, epoch_steps=20000, save_steps=300000, show_progress=False)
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
trainer: tonic_trl.Trainer(steps=300000, epoch_steps=20000, save_steps=300000, show_progress=False)
