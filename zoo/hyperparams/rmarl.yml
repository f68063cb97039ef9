# RMARL hyperparameters (the paper's Table I)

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
  perturbation_radius: 1.0  # d
  gda_steps: 20
  gda_mode: simultaneous
  adversary_net_arch: [64, 64]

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
# (rl-baselines3-zoo's keys); MADDPG's settings of benchmarks/learning_signal.py with a small radius and
# 2 GDA steps, whose committed result shows the learning signal (at its best evaluation point)
sisl/multiwalker_v10:
  n_timesteps: 60000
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
  perturbation_radius: 0.05
  gda_steps: 2

# Named option sets of the same algorithm (`zoo robustness --victims rmarl:<name>`,
# `zoo train --algo rmarl --variant <name>`), applied on top of the scenario's block. The components
# (opponent, perturbation_sampling, actor_losses, critic_data) are sb3_rmarl/rmarl/components.py's.
variants:
  alternating:  # the authors' code: an actor step, then an adversary step against the refreshed actor
    gda_mode: alternating
  noisy_adversary:  # the authors' option: truncated-normal noise (std 0.5) under the adversary's output
    perturbation_sampling: {noise_std: 0.5}
  # Components against co-adaptation to the own adversary; values not tuned yet.
  clean_mix:  # half the training samples clean
    perturbation_sampling: {clean_prob: 0.5}
  random_radius:  # each sample's perturbation scaled by u ~ U(0, 1)
    perturbation_sampling: {random_radius: true}
  league:  # actors face one of the 10 newest snapshots (one per 50 updates) or the current adversary
    opponent: {name: population, size: 10, snapshot_interval: 50}
  stochastic:  # noise under the adversary and a random radius
    perturbation_sampling: {noise_std: 0.5, random_radius: true}
  # SA-PPO-style smoothness of the actors inside the ball (3 PGD steps per update). On trained simple_spread
  # models the penalty's actor gradient at weight 1 is several times the -Q term's (benchmarks/smoothness_scale.py):
  # 0.1 makes the two comparable, 0.01 a tenth; 1.0 makes the actors ignore their input.
  smooth:
    actor_losses: [{name: smoothness, coef: 0.1, steps: 3}]
  smooth_light:
    actor_losses: [{name: smoothness, coef: 0.01, steps: 3}]
  smooth_strong:
    actor_losses: [{name: smoothness, coef: 1.0, steps: 3}]
  # smooth's actors were flat around o (where the PGD search starts) and decoded rho(o) all the same
  # (docs/results/robustness_simple_spread.md): these two close that gap in two ways
  smooth_consistent:  # the adversary's own perturbation is a candidate worst case of the term too
    actor_losses: [{name: smoothness, coef: 0.1, steps: 3, adversary_candidate: true}]
  smooth_clean:  # SA-PPO / SA-DDPG's recipe: the actors train on clean observations, with the term
    perturbation_sampling: {clean_prob: 1.0}
    critic_data: {name: clean}
    actor_losses: [{name: smoothness, coef: 0.1, steps: 3}]
  # smooth_clean under its literature name (the same options, so the same runs in the robustness grid):
  # MADDPG whose actors are regularised to be smooth around the clean observations they train on, the state-
  # adversarial regulariser of SA-DDPG (Zhang et al., NeurIPS 2020: max over the ball of ||pi(s) - pi(s')||^2)
  # on MADDPG, as ERNIE does for multi-agent policies (Bukharin et al., NeurIPS 2023: adversarial regularisation
  # of the policies' Lipschitz constant). Ours differs: the term is the squared change of each actor's
  # Gumbel-Softmax action distribution (not of a deterministic action), at a delta of 3 PGD steps in the l_inf
  # ball of the training radius (not SA-DDPG's SGLD or convex bound, not ERNIE's Stackelberg form), at a fixed
  # radius and weight (SA-DDPG ramps the radius up), beside MADDPG's centralized critics on true observations
  # (ERNIE also regularises against changes of the other agents' actions; we do not), and its actors take RMARL's
  # gda_steps steps on each minibatch (SA-DDPG and MADDPG take one). RMARL's adversary still trains, but no actor
  # ever sees it.
  sa_maddpg:
    perturbation_sampling: {clean_prob: 1.0}
    critic_data: {name: clean}
    actor_losses: [{name: smoothness, coef: 0.1, steps: 3}]
  # Madry-style: the actors face the per-sample worst case on their critics (5 PGD steps per update)
  # on the perturbed half (or three quarters) of the samples, not the adversary network's pattern
  worst_case_half_clean:
    opponent: {name: critic_worst_case, steps: 5}
    perturbation_sampling: {clean_prob: 0.5}
  worst_case_quarter_clean:
    opponent: {name: critic_worst_case, steps: 5}
    perturbation_sampling: {clean_prob: 0.25}
  worst_case_mostly_clean:  # three quarters clean: less clean cost than worst_case_half_clean
    opponent: {name: critic_worst_case, steps: 5}
    perturbation_sampling: {clean_prob: 0.75}
  worst_case_half_radius:  # trained inside half the attack's ball (d = 0.5 for the adversary and the worst case)
    perturbation_radius: 0.5
    opponent: {name: critic_worst_case, steps: 5}
    perturbation_sampling: {clean_prob: 0.5}
  worst_case_clean_critic: &robust  # worst_case_half_clean with clean rollouts and critic targets (MADDPG's critic data)
    opponent: {name: critic_worst_case, steps: 5}
    perturbation_sampling: {clean_prob: 0.5}
    critic_data: {name: clean}
  # sb3_rmarl.rmarl.ROBUST_OPTIONS; the configuration the recommended one starts from
  robust: *robust
  # robust trained inside half the threat's ball: in the robustness grid, its training at d is robust's at d / 2
  # (one training, shared), so it shows what a user gets who trains at half the radius they fear
  robust_half_radius:
    <<: *robust
    perturbation_radius: 0.5
  # Where robust's clean cost comes from: its 20 actor steps per update (Table I's GDA steps; MADDPG takes one),
  # or its perturbed samples (half of them; here a quarter)
  robust_one_step:
    <<: *robust
    gda_steps: 1
  robust_mostly_clean:
    <<: *robust
    perturbation_sampling: {clean_prob: 0.75}
  # both: robust_mostly_clean (spread's clean cost gone) with one actor step per update, as MADDPG takes: does
  # either keep speaker_listener's speakers alive, as robust_decoded_low_lr's smaller steps do?
  robust_one_step_mostly_clean:
    <<: *robust
    gda_steps: 1
    perturbation_sampling: {clean_prob: 0.75}
  # robust, with the actors reading the env's codes decoded (sb3_rmarl/common/one_hot.py: the speaker's message
  # stays intact under any perturbation of radius below 1/2, the goal's colour below 1/4); on an env that declares
  # no codes it trains what robust trains
  robust_decoded:
    <<: *robust
    decode_one_hot: true
  # robust_decoded at a tenth of Table I's learning rate (actors, critics and adversaries). On speaker_listener
  # every robust speaker's actor ends with a hidden layer that is constant over the goals (ReLU units that never
  # fire; with tanh, saturated ones): one word for every goal, and no gradient left to learn another
  # (docs/results/speaker_words_frontier_simple_speaker_listener.md). The likely cause: Adam's steps on a speaker
  # gradient that is noise until the listener reads the message; smaller steps keep its layers alive. Not the 20
  # actor steps per update: the speakers of robust_one_step and robust_one_step_mostly_clean (one step) die too
  robust_decoded_low_lr:
    <<: *robust
    decode_one_hot: true
    learning_rate: 0.001
  # robust_decoded_low_lr (its speakers keep speaking) on three-quarters-clean samples (robust_mostly_clean: the
  # clean cost of spread gone)
  robust_decoded_low_lr_mostly_clean: &decoded_low_lr_mostly_clean
    <<: *robust
    decode_one_hot: true
    learning_rate: 0.001
    perturbation_sampling: {clean_prob: 0.75}
  # The recommended configuration (sb3_rmarl.rmarl.recommended_options; judged on the robustness pages of
  # docs/results/ against every other candidate)
  recommended: *decoded_low_lr_mostly_clean
  # robust_decoded_low_lr_mostly_clean trained inside half the threat's ball (as robust_half_radius: in the
  # robustness grid its training at d is that one's at d / 2, shared): does the smaller ball buy back the clean cost
  # that the full one takes at d = 0.5, and how much of the worst case does it give up?
  robust_decoded_low_lr_mostly_clean_half_radius:
    <<: *decoded_low_lr_mostly_clean
    perturbation_radius: 0.5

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
  perturbation_radius: 0.05
  gda_steps: 1
