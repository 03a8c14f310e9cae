name: parking_bay_lines
task: parking
description: Do not touch the goal bay's side lines, r_R = -1 per step of violation (task feature)
expression: -violation
