after_training: null
agent: tonic.torch.agents.TRPO()
before_training: null
checkpoint: last
environment: tonic.environments.Gym('InvertedDoublePendulum-v5')
environment_name: null
header: import tonic.torch
name: Tonic-TRPO
parallel: 1
path: null
seed: 1
sequential: 1
test_environment: null
trainer: tonic.Trainer(steps=int(300000), show_progress=False)
