# PPO priors (rl_zoo3 values).
default:
  n_timesteps: 1.0e5
  policy: MlpPolicy
cartpole:
  n_envs: 8
  n_timesteps: 1.0e5
  policy: MlpPolicy
  n_steps: 32
  batch_size: 256
  gae_lambda: 0.8
  gamma: 0.98
  n_epochs: 20
  ent_coef: 0.0
  learning_rate: lin_0.001
  clip_range: lin_0.2
mountaincar:
  normalize: false
  n_envs: 1
  n_timesteps: 2.0e4
  policy: MlpPolicy
  batch_size: 256
  n_steps: 8
  gamma: 0.9999
  learning_rate: 7.77e-05
  ent_coef: 0.00429
  clip_range: 0.1
  n_epochs: 10
  gae_lambda: 0.9
  max_grad_norm: 5
  vf_coef: 0.19
  use_sde: true
  policy_kwargs: "dict(log_std_init=-3.29, ortho_init=False)"
highway: &highway
  n_envs: 4
  n_timesteps: 2.0e5
  policy: MlpPolicy
  n_steps: 128
  batch_size: 64
  gamma: 0.8
  learning_rate: 5.0e-4
  policy_kwargs: "dict(net_arch=[256, 256])"
highway-fast: *highway
