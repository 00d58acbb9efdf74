# No current (the paper's scenario 1).
name: none
cases: {no_current: [0.0, 0.0, 0.0]}
modes: [blind]
