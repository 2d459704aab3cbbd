after_training: null
agent: tonic.torch.agents.SAC()
before_training: null
checkpoint: last
environment: tonic.environments.Gym('HalfCheetah-v5')
environment_name: null
header: import tonic.torch
name: Tonic-SAC
parallel: 1
path: null
seed: 7
sequential: 1
test_environment: null
trainer: tonic.Trainer(steps=int(100000), epoch_steps=int(10000), show_progress=False)
