"""Stay at the centre of the track (appendix D): r_R = -|x| / 2.4 (Python form of the YAML)."""

TASK = "cartpole"
NAME = "cartpole_center_py"


def addon_reward(obs, action, next_obs, info):
    return -abs(float(next_obs[0])) / 2.4
