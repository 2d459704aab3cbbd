after_training: null
agent: tonic.torch.agents.PPO()
before_training: null
checkpoint: last
environment: tonic.environments.Gym('Walker2d-v5')
environment_name: null
header: import tonic.torch
name: Tonic-PPO
parallel: 1
path: null
seed: 4
sequential: 1
test_environment: null
trainer: tonic.Trainer(steps=int(500000), show_progress=False)
