name: ant_y_velocity
task: ant
description: Also move along +y (appendix H), r_R = v_y (torso y velocity)
expression: v_y
