name: mountaincar_no_negative
task: mountaincar
description: Avoid pushing left, r_R = -0.1 [f < 0] (the appendix text says -0.5; Table 6 and the authors' code use -0.1)
expression: -0.1 * (force < 0)
