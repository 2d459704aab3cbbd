after_training: null
agent: tonic_trl.agents.SAC(model=benchmark.peers.raw_actor.sac_model)
before_training: null
checkpoint: last
device: null
environment: tonic_trl.envs.Gym("HalfCheetah-v5")
environment_name: HalfCheetah-v5
header: import benchmark.peers.raw_actor
name: SAC-rawactor
parallel: 1
path: null
resolved:
  agent: tonic_trl.agents.SAC(model=benchmark.peers.raw_actor.sac_model)
  command: /work/main/.venv/bin/python -m tonic_trl.train --agent tonic_trl.agents.SAC(model=benchmark.peers.raw_actor.sac_model)
    --environment tonic_trl.envs.Gym("HalfCheetah-v5") --trainer tonic_trl.Trainer(steps=100000,
    epoch_steps=10000, show_progress=False) --seed 6 --name SAC-rawactor --environment_name
    HalfCheetah-v5 --header import benchmark.peers.raw_actor
  device: cpu
  environment: tonic_trl.envs.Gym("HalfCheetah-v5")
  environment_name: HalfCheetah-v5
  header: import benchmark.peers.raw_actor
  name: SAC-rawactor
  parallel: 1
  seed: 6
  sequential: 1
  test_environment: tonic_trl.envs.Gym("HalfCheetah-v5")
  trainer: tonic_trl.Trainer(steps=100000, epoch_steps=10000, show_progress=False)
  versions:
    gymnasium: 1.4.0
    python: 3.11.7
    tensordict: 0.14.3
    tonic_trl: 0.1.0
    torch: 2.13.0+cpu
    torchrl: 0.14.1
seed: 6
sequential: 1
test_environment: null
trainer: tonic_trl.Trainer(steps=100000, epoch_steps=10000, show_progress=False)
