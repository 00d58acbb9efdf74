# The paper's constant current ν_f = [−0.1, 0.2, 0] m/s (scenario 2), the predictor blind to it.
name: paper
cases: {current: [-0.1, 0.2, 0.0]}
modes: [blind]
