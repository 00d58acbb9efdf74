# A "paper-like" set: the same diagonal Q, R but the plain terminal weight P = 10 Q that a
# formulation without a terminal-cost analysis uses (the paper publishes neither).
nu: [0.5, 0.5, 0.2]
eta: [1.0, 1.0, 0.5]
integral: [10.0, 10.0]
delay: [40.0, 40.0]
input: [40.0, 40.0]
terminal: scaled
terminal_factor: 10.0
