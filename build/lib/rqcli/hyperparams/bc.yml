# Behaviour cloning priors (imitation's BC). n_epochs over the demonstrations.
default:
  demo_episodes: 100
  n_epochs: 10
  batch_size: 64
  policy_kwargs: "dict(net_arch=[64, 64])"
