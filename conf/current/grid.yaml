# A speed × direction grid of currents (directions from north, clockwise), blind predictor.
name: grid
cases: {}
grid_speeds: [0.0, 0.1, 0.2, 0.3, 0.4, 0.5]
grid_directions_deg: [0.0, 45.0, 90.0, 135.0, 180.0, 225.0, 270.0, 315.0]
modes: [blind]
