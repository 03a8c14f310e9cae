# Soft (max-entropy) DQN priors, keyed by task (rl_zoo3 style). Paper: appendix E.2, Table 2
# (learning rate, steps) on top of rl_zoo3's DQN entries; alpha from Table 4.
default:
  n_timesteps: 1.0e5
  policy: MlpPolicy
  alpha: 1.0
cartpole:
  n_timesteps: 1.0e5        # Table 2
  policy: MlpPolicy
  alpha: 1.0                # Table 4
  learning_rate: 2.3e-3     # Table 2
  batch_size: 64
  buffer_size: 100000
  learning_starts: 1000
  gamma: 0.99
  target_update_interval: 10
  train_freq: 256
  gradient_steps: 128
  exploration_fraction: 0.16
  exploration_final_eps: 0.04
  policy_kwargs: "dict(net_arch=[256, 256])"
highway: &highway
  n_timesteps: 5.0e5        # Table 2
  policy: MlpPolicy
  alpha: 1.0
  learning_rate: 1.0e-4
  gamma: 0.8
  buffer_size: 15000
  batch_size: 32
  learning_starts: 200
  target_update_interval: 50
  train_freq: 1
  gradient_steps: 1
  exploration_fraction: 0.7
  exploration_final_eps: 0.05
  policy_kwargs: "dict(net_arch=[256, 256])"
highway-fast: *highway
