"""Avoid pushing left (appendix D / Table 6): r_R = -0.1 on each step with force f < 0."""

TASK = "mountaincar"
NAME = "mountaincar_no_negative"


def addon_reward(obs, action, next_obs, info):
    return -0.1 if float(action[0]) < 0 else 0.0
