# The paper's sensors (spec §9): y = [η, ν_r], the pose and the velocity through the water.
# noise null: the scenario's plant pose_noise and velocity_noise (zero in the paper's runs).
suite: paper
noise: null
