# Q, R, P from a JSON file, e.g. the weights_after.json that experiments/tune.py writes:
#   python experiments/track.py weights=from_file weights.file=outputs/tune/<date>/weights_after.json
# The file needs "Q" and "P" (10 × 10 with integral action, else 8 × 8) and "R" (2 × 2), each
# symmetric positive definite; a missing file or key, a wrong shape or a matrix that is not
# SPD stops the run at start with an error naming weights.file. The Bryson scales are unused.
source: file
file: null                 # required: the path of the JSON file
