after_training: null
agent: tonic_trl.agents.TD4()
before_training: null
checkpoint: last
environment: tonic_trl.envs.ControlSuite('cartpole-swingup')
environment_name: cartpole-swingup
header: import torch; torch.set_num_threads(1)
name: TD4
parallel: 1
path: null
resolved:
  agent: tonic_trl.agents.TD4()
  command: /tmp/venv/bin/python -m tonic_trl.train --agent tonic_trl.agents.TD4()
    --environment tonic_trl.envs.ControlSuite('cartpole-swingup') --trainer tonic_trl.Trainer(steps=150000,
    epoch_steps=10000, save_steps=150000, show_progress=False) --seed 1 --name TD4
    --environment_name cartpole-swingup --header import torch; torch.set_num_threads(1)
  environment: tonic_trl.envs.ControlSuite('cartpole-swingup')
  environment_name: cartpole-swingup
  header: import torch; torch.set_num_threads(1)
  name: TD4
  parallel: 1
  seed: 1
  sequential: 1
  test_environment: tonic_trl.envs.ControlSuite('cartpole-swingup')
  trainer: tonic_trl.Trainer(steps=150000, epoch_steps=10000, save_steps=150000, show_progress=False)
  versions:
    gymnasium: 1.4.0
    python: 3.11.7
    tensordict: 0.14.3
    tonic_trl: 0.1.0
    tonic_trl_commit: 9a5d46b10c6863cc4c37bf8dce423a0b6a715ece
    torch: 2.13.0+cpu
    torchrl: 0.14.1
seed: 1
sequential: 1
test_environment: null
trainer: tonic_trl.Trainer(steps=150000, epoch_steps=10000, save_steps=150000, show_progress=False)
