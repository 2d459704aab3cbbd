after_training: null
agent: tonic_trl.agents.DrQv2(replay=tonic_trl.replays.FrameBuffer(frames=3, size=2000,
  return_steps=3, batch_iterations=1, batch_size=32, steps_before_batches=500, steps_between_batches=2),
  exploration=tonic_trl.agents.drqv2.ScheduledNormalActionNoise(tonic_trl.agents.drqv2.LinearSchedule(1.0,
  0.1, 2000), start_steps=500), std_schedule=tonic_trl.agents.drqv2.LinearSchedule(1.0,
  0.1, 2000))
before_training: null
checkpoint: last
device: cpu
environment: tonic_trl.envs.ControlSuite('cartpole-balance', from_pixels=True)
environment_name: null
header: null
name: DrQv2-cpu-2k
parallel: 1
path: null
resolved:
  agent: tonic_trl.agents.DrQv2(replay=tonic_trl.replays.FrameBuffer(frames=3, size=2000,
    return_steps=3, batch_iterations=1, batch_size=32, steps_before_batches=500, steps_between_batches=2),
    exploration=tonic_trl.agents.drqv2.ScheduledNormalActionNoise(tonic_trl.agents.drqv2.LinearSchedule(1.0,
    0.1, 2000), start_steps=500), std_schedule=tonic_trl.agents.drqv2.LinearSchedule(1.0,
    0.1, 2000))
  command: /work/scratch/frozen_speed/.venv/bin/python -m tonic_trl.train --agent
    tonic_trl.agents.DrQv2(replay=tonic_trl.replays.FrameBuffer(frames=3, size=2000,
    return_steps=3, batch_iterations=1, batch_size=32, steps_before_batches=500, steps_between_batches=2),
    exploration=tonic_trl.agents.drqv2.ScheduledNormalActionNoise(tonic_trl.agents.drqv2.LinearSchedule(1.0,
    0.1, 2000), start_steps=500), std_schedule=tonic_trl.agents.drqv2.LinearSchedule(1.0,
    0.1, 2000)) --environment tonic_trl.envs.ControlSuite('cartpole-balance', from_pixels=True)
    --trainer tonic_trl.Trainer(steps=2000, epoch_steps=500, save_steps=2000, test_episodes=1)
    --name DrQv2-cpu-2k --seed 0 --device cpu
  device: cpu
  environment: tonic_trl.envs.ControlSuite('cartpole-balance', from_pixels=True)
  environment_name: cartpole-balance
  header: null
  name: DrQv2-cpu-2k
  parallel: 1
  seed: 0
  sequential: 1
  test_environment: tonic_trl.envs.ControlSuite('cartpole-balance', from_pixels=True)
  threads: 1
  trainer: tonic_trl.Trainer(steps=2000, epoch_steps=500, save_steps=2000, test_episodes=1)
  versions:
    dm-control: 1.0.54
    gymnasium: 1.4.0
    mujoco: 4.2.0
    pybullet: 3.2.7
    python: 3.11.7
    tensordict: 0.14.3
    tonic_trl: 0.1.0
    tonic_trl_commit: 54b108b6edbd8bb16c162a9c9bc6e9e7ad67db2d
    torch: 2.13.0+cpu
    torchrl: 0.14.1
seed: 0
sequential: 1
test_environment: null
threads: null
trainer: tonic_trl.Trainer(steps=2000, epoch_steps=500, save_steps=2000, test_episodes=1)
