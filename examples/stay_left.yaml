name: stay_left
task: cartpole
description: Stay left of the centre (x <= -0.5); the YAML twin of stay_left.py
expression: -max(x + 0.5, 0.0) / 2.4
