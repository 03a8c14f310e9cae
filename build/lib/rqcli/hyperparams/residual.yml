# Residual Q-learning defaults (appendix Table 4). Other hyperparameters come from the
# prior's algorithm entry for the task (soft-dqn.yml / sac.yml ...).
#   omega_prime = omega * alpha,  alpha_hat: temperature of the customized policy.
default:
  omega_prime: 1.0
  alpha_hat: 1.0
cartpole:
  omega_prime: 1.0
  alpha_hat: 1.0
mountaincar:
  omega_prime: 0.1
  alpha_hat: 0.1
highway: &highway
  omega_prime: 1.0
  alpha_hat: 1.0
highway-fast: *highway
parking:
  omega_prime: 0.0097
  alpha_hat: auto
  warmstart_steps: 100000
  warmstart_scale: 10.0
# MuJoCo (appendix H gives no values): omega' = the SAC prior's own learned ent_coef
# (omega = 1), alpha_hat learned as in the prior.
hopper: &mujoco
  omega_prime: prior
  alpha_hat: auto
ant: *mujoco
humanoid: *mujoco
