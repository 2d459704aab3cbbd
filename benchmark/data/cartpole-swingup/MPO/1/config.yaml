after_training: null
agent: tonic_trl.agents.MPO()
before_training: null
checkpoint: last
environment: tonic_trl.envs.ControlSuite('cartpole-swingup')
environment_name: cartpole-swingup
header: null
name: MPO
parallel: 1
path: null
resolved:
  agent: tonic_trl.agents.MPO()
  command: /tmp/venv/bin/python -m tonic_trl.train --agent tonic_trl.agents.MPO()
    --environment tonic_trl.envs.ControlSuite('cartpole-swingup') --trainer tonic_trl.Trainer(steps=150000,
    epoch_steps=10000, save_steps=50000, show_progress=False) --seed 1 --name MPO
    --environment_name cartpole-swingup
  environment: tonic_trl.envs.ControlSuite('cartpole-swingup')
  environment_name: cartpole-swingup
  header: null
  name: MPO
  parallel: 1
  seed: 1
  sequential: 1
  test_environment: tonic_trl.envs.ControlSuite('cartpole-swingup')
  trainer: tonic_trl.Trainer(steps=150000, epoch_steps=10000, save_steps=50000, show_progress=False)
  versions:
    gymnasium: 1.4.0
    python: 3.11.7
    tensordict: 0.14.3
    tonic_trl: 0.1.0
    tonic_trl_commit: 3e3369b88a0d780dc38ff13c41c50a15ef015134
    torch: 2.13.0+cpu
    torchrl: 0.14.1
resumes:
- checkpoint: cartpole-swingup/MPO/1/checkpoints/step_50000.pt
  command: /tmp/venv/bin/python -m tonic_trl.train --path cartpole-swingup/MPO/1 --checkpoint
    last
seed: 1
sequential: 1
test_environment: null
trainer: tonic_trl.Trainer(steps=150000, epoch_steps=10000, save_steps=50000, show_progress=False)
