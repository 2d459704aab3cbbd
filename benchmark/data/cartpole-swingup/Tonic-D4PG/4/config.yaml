after_training: null
agent: tonic.torch.agents.D4PG()
before_training: null
checkpoint: last
environment: tonic.environments.ControlSuite('cartpole-swingup')
environment_name: null
header: import tonic.torch
name: Tonic-D4PG
parallel: 1
path: null
seed: 4
sequential: 1
test_environment: null
trainer: tonic.Trainer(steps=int(150000), epoch_steps=int(10000), show_progress=False)
