# MADDPG hyperparameters (the paper's Table I; Lowe et al. 2017)

# Keys are constructor arguments of the algorithm, plus run keys: n_timesteps, n_envs, env_kwargs,
# continuous_actions. `default` applies to every scenario; a scenario block overrides it.
default:
  n_timesteps: 250000  # 10k episodes of 25 steps (paper Table I)
  n_envs: 1
  learning_rate: 0.01
  gamma: 0.95
  buffer_size: 1000000
  batch_size: 1024
  tau: 0.01
  learning_starts: 25600  # batch_size * 25: the authors start once the buffer holds that much
  train_freq: 100
  gradient_steps: 1
  max_grad_norm: 0.5
  policy_kwargs:
    net_arch: [64, 64]

collect_treasure_v1:  # 8 agents: a larger budget
  n_timesteps: 500000

simple_v3:
  n_timesteps: 250000

simple_adversary_v3:
  n_timesteps: 250000

simple_crypto_v3:
  n_timesteps: 250000

simple_formation_v1:
  n_timesteps: 250000

simple_line_v1:
  n_timesteps: 250000

simple_push_v3:  # keep-away (KA), a paper scenario: Table I values
  n_timesteps: 250000
  batched_env: true  # the same episodes as mpe2's env, stepped as NumPy arrays (wrappers/batched_mpe.py)

simple_reference_v3:
  n_timesteps: 250000

simple_speaker_listener_v4:  # cooperative communication (CC), a paper scenario: Table I values
  n_timesteps: 250000
  batched_env: true  # the same episodes as mpe2's env, stepped as NumPy arrays (wrappers/batched_mpe.py)

simple_spread_v3:  # cooperative navigation (CN), a paper scenario: Table I values
  n_timesteps: 250000
  batched_env: true  # the same episodes as mpe2's env, stepped as NumPy arrays (wrappers/batched_mpe.py)

simple_tag_v3:
  n_timesteps: 250000

simple_world_comm_v3:
  n_timesteps: 250000

# PettingZoo SISL (extra sisl): torques in [-1, 1], so the deterministic head, explored with normal noise
# (rl-baselines3-zoo's keys); the settings of benchmarks/learning_signal.py, whose committed result
# does not clear the learning-signal bar (the walkers stand in some episodes only): a starting point
sisl/multiwalker_v10:
  n_timesteps: 160000
  learning_rate: 0.0005
  gamma: 0.99
  tau: 0.005
  buffer_size: 100000
  batch_size: 256
  learning_starts: 1000
  train_freq: 1
  gradient_steps: 1
  noise_type: normal
  noise_std: 0.1

# waterworld (PettingZoo 1.25 only; thrusts in [-1, 1]): the settings of benchmarks/learning_signal.py
sisl/waterworld_v4:
  n_timesteps: 60000
  learning_rate: 0.0005
  gamma: 0.95
  tau: 0.005
  buffer_size: 100000
  batch_size: 512
  learning_starts: 1000
  train_freq: 1
  gradient_steps: 1
  actor_regularization: 0.1
  noise_type: normal
  noise_std: 0.1

# Named option sets (`zoo robustness --victims maddpg:<name>`, `zoo train --algo maddpg --variant <name>`), applied
# on top of the scenario's block
variants:
  # the actors read the env's codes decoded (sb3_rmarl/common/one_hot.py: the speaker's message stays intact under
  # any perturbation of radius below 1/2, the goal's colour below 1/4); on an env that declares no codes it trains
  # what maddpg trains
  decoded:
    decode_one_hot: true
