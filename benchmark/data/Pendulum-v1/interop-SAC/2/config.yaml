command: 'python -m benchmark.interop --loss sac --seed 2 --root /work/scratch/interop_data'
commit: b59d80ff51784444363204ab4da4671ba365dde3
torch: 2.13.0+cpu
torchrl: 0.14.1
tensordict: 0.14.3
