# @package _global_
# The Otter on a waypoint mission (spec §11): legs of 200, 150, 180 and 150 m joined by
# arcs of 10 m radius, at 1 m/s, under a 0.3 m/s current (towards 312°) that the EKF
# estimates; the path-following NMPC against the ALOS (docs/path_following.md).
#   python experiments/track.py experiment=otter_mission controller.realtime=false
defaults:
  - override /vehicle: otter
  - override /scenario: otter
  - override /current: paper
task: path_following
path:
  kind: waypoints
  points: [[0.0, 0.0], [200.0, 0.0], [200.0, 150.0], [50.0, 250.0], [50.0, 100.0]]
  turn_radius: 10.0
  speed: 1.0
current:
  cases: {current: [0.2, -0.2236, 0.0]}
  modes: [estimated]
