# The LQR gain-switching controller alone (one Riccati gain per section, same error state).
kind: lqr
horizon: 30               # only sets the preview length of the reference
integral: true
integral_limit: 10.0
integral_gate: 2.0
realtime: false
baseline: false
