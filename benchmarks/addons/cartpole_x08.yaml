name: cartpole_x08
task: cartpole
description: Hold the cart at x = 0.8 (an earlier request's second add-on for the trade-off knob)
expression: -abs(x - 0.8) / 2.4
