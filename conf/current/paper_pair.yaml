# The paper's two scenarios, and for the current the two ways of using a known current:
# blind (the paper), aware (trims recomputed for it), told (the error model is told it).
name: paper_pair
cases: {no_current: [0.0, 0.0, 0.0], current: [-0.1, 0.2, 0.0]}
modes: [blind, aware, told]
