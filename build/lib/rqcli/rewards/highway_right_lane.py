"""Keep to the right lane (appendix eq. 35): r_R = 0.5 * lane / (lanes - 1), lane 0 = leftmost."""

TASK = "highway"
NAME = "highway_right_lane_py"


def addon_reward(obs, action, next_obs, info):
    return 0.5 * info["lane_index"] / (info["lanes"] - 1)
