"""Also move along +y (appendix H): r_R = v_y, the torso's y velocity reported by Humanoid-v5."""

TASK = "humanoid"
NAME = "humanoid_y_velocity"


def addon_reward(obs, action, next_obs, info):
    return float(info["y_velocity"])
