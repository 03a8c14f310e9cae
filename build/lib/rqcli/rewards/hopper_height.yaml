name: hopper_height
task: hopper
description: Jump higher (appendix H), r_R = z (torso height)
expression: z
