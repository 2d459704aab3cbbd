after_training: null
agent: tonic_trl.agents.PPO(model=benchmark.peers.raw_actor.ppo_model)
before_training: null
checkpoint: last
device: null
environment: tonic_trl.envs.Gym("Walker2d-v5")
environment_name: Walker2d-v5
header: import benchmark.peers.raw_actor
name: PPO-rawactor
parallel: 1
path: null
resolved:
  agent: tonic_trl.agents.PPO(model=benchmark.peers.raw_actor.ppo_model)
  command: /work/main/.venv/bin/python -m tonic_trl.train --agent tonic_trl.agents.PPO(model=benchmark.peers.raw_actor.ppo_model)
    --environment tonic_trl.envs.Gym("Walker2d-v5") --trainer tonic_trl.Trainer(steps=500000,
    show_progress=False, final_epoch=True) --seed 1 --name PPO-rawactor --environment_name
    Walker2d-v5 --header import benchmark.peers.raw_actor
  device: cpu
  environment: tonic_trl.envs.Gym("Walker2d-v5")
  environment_name: Walker2d-v5
  header: import benchmark.peers.raw_actor
  name: PPO-rawactor
  parallel: 1
  seed: 1
  sequential: 1
  test_environment: tonic_trl.envs.Gym("Walker2d-v5")
  trainer: tonic_trl.Trainer(steps=500000, show_progress=False, final_epoch=True)
  versions:
    dm-control: 1.0.52
    gymnasium: 1.4.0
    mujoco: 4.0.1
    pybullet: 3.2.7
    python: 3.11.7
    tensordict: 0.14.3
    tonic_trl: 0.1.0
    torch: 2.13.0+cpu
    torchrl: 0.14.1
seed: 1
sequential: 1
test_environment: null
trainer: tonic_trl.Trainer(steps=500000, show_progress=False, final_epoch=True)
