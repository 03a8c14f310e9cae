name: cartpole_right
task: cartpole
description: Hold the cart at x = +1 (a visibly different behaviour, for the omega' sweep benchmark)
expression: -abs(x - 1.0) / 2.4
