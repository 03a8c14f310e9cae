name: cartpole_center
task: cartpole
description: Stay at the centre of the track (appendix D), r_R = -|x| / 2.4
expression: -abs(x) / 2.4
