"""Do not touch the goal bay's side lines (appendix D): r_R = -1 on each step the car's outline
intersects either line. Computed from the observation alone: ego and goal x, y (scaled by 100)
and cos/sin of their headings, as laid out by the parking task."""

import math

from rqcli.tasks.parking import touches_bay_lines

TASK = "parking"
NAME = "parking_bay_lines"


def addon_reward(obs, action, next_obs, info):
    ego, goal = next_obs[:6], next_obs[6:12]
    car_xy, goal_xy = (ego[0] * 100, ego[1] * 100), (goal[0] * 100, goal[1] * 100)
    car_heading, goal_heading = math.atan2(ego[5], ego[4]), math.atan2(goal[5], goal[4])
    return -1.0 if touches_bay_lines(car_xy, car_heading, goal_xy, goal_heading) else 0.0
