name: humanoid_y_velocity
task: humanoid
description: Also move along +y (appendix H), r_R = v_y
expression: v_y
