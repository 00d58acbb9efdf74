# GNSS, compass and gyro (spec §9): y = [x, y, ψ, ẋ, ẏ, r], position and velocity over ground in
# {I}, heading, yaw rate; the velocity through the water is not measured (needs mode estimated).
suite: gnss
noise: [0.1, 0.1, 0.01, 0.02, 0.02, 0.005]   # [m, m, rad, m/s, m/s, rad/s]
