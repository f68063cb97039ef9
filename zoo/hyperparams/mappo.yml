# MAPPO hyperparameters (marlbenchmark/on-policy's MPE settings where they matter; tuned on simple_spread,
# see benchmarks/results/mappo/). Discrete actions as the reference plays MPE; 16 parallel envs.
# The paper runs MAPPO on the cooperative scenarios only: competitive ones train on team rewards here.
default:
  n_timesteps: 1000000
  n_envs: 16
  continuous_actions: false
  learning_rate: 0.0007
  n_steps: 100
  batch_size: 400
  n_epochs: 10
  gamma: 0.99
  gae_lambda: 0.95
  clip_range: 0.2
  clip_range_vf: 0.2
  ent_coef: 0.01
  vf_coef: 1.0
  huber_delta: 10.0
  max_grad_norm: 10.0
  policy_kwargs:
    net_arch: [64, 64]

collect_treasure_v1:  # 8 agents
  n_timesteps: 2000000

simple_v3:
  n_timesteps: 1000000

simple_adversary_v3:  # competitive: only with every agent on the team-sum reward
  team_reward: true

simple_crypto_v3:  # competitive: only with every agent on the team-sum reward
  team_reward: true

simple_formation_v1:
  n_timesteps: 1000000

simple_line_v1:
  n_timesteps: 1000000

simple_push_v3:  # competitive: only with every agent on the team-sum reward
  team_reward: true
  batched_env: true  # the same episodes as mpe2's env, stepped as NumPy arrays (wrappers/batched_mpe.py)

simple_reference_v3:
  n_timesteps: 1000000

simple_speaker_listener_v4:
  n_timesteps: 1000000
  batched_env: true  # the same episodes as mpe2's env, stepped as NumPy arrays (wrappers/batched_mpe.py)

simple_spread_v3:
  n_timesteps: 1000000
  batched_env: true  # the same episodes as mpe2's env, stepped as NumPy arrays (wrappers/batched_mpe.py)

simple_tag_v3:  # competitive: only with every agent on the team-sum reward
  team_reward: true

simple_world_comm_v3:  # competitive: only with every agent on the team-sum reward
  team_reward: true

# PettingZoo SISL (extra sisl): its torques in [-1, 1] are Box actions; the settings of
# benchmarks/learning_signal.py, whose committed result shows the learning signal
sisl/multiwalker_v10:
  n_timesteps: 100000
  n_envs: 8
  continuous_actions: true
  learning_rate: 0.0003
  n_steps: 256
  batch_size: 512
  n_epochs: 5

# waterworld (PettingZoo 1.25 only; thrusts in [-1, 1]): the settings of benchmarks/learning_signal.py
sisl/waterworld_v4:
  n_timesteps: 200000
  n_envs: 8
  continuous_actions: true
  learning_rate: 0.0003
  n_steps: 250
  batch_size: 500
  n_epochs: 10
