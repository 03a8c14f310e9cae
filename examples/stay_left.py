"""A Python add-on: reward the cart for staying left of the centre (its YAML twin: stay_left.yaml).

Python add-ons run code: load only files you trust. ``info`` holds the env's info plus the
task's features (``x``, ``theta``, ...).
"""

TASK = "cartpole"
NAME = "stay_left"


def addon_reward(obs, action, next_obs, info):
    return -max(info["x"] + 0.5, 0.0) / 2.4
