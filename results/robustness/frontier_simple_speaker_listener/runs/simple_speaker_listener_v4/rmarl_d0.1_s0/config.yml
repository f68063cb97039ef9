adversary_net_arch:
- 64
- 64
batch_size: 1024
batched_env: true
buffer_size: 1000000
gamma: 0.95
gda_mode: simultaneous
gda_steps: 20
gradient_steps: 1
learning_rate: 0.01
learning_starts: 25600
max_grad_norm: 0.5
n_envs: 1
n_timesteps: 250000
perturbation_radius: 0.1
policy_kwargs:
  net_arch:
  - 64
  - 64
tau: 0.01
train_freq: 100
