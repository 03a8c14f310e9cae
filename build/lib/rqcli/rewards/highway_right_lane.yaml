name: highway_right_lane
task: highway
description: Keep to the right lane (appendix eq. 35), r_R = 0.5 lane / (lanes - 1), lane 0 = leftmost
expression: 0.5 * lane_index / (lanes - 1)
