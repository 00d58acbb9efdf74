# Local parallel runs of a multirun with Hydra's joblib launcher (one process per job, loky):
#   python experiments/track.py -m hydra/launcher=joblib controller.horizon=10,20,30
#   python experiments/track.py -m hydra/launcher=joblib hydra.launcher.n_jobs=4 ...
# Needs the plugin: pip install -e '.[cluster]' (hydra-joblib-launcher).
#
# This file has the plugin's own name, so Hydra validates it against the plugin's structured
# config (hydra_plugins/hydra_joblib_launcher/config.py, which holds every key and its default)
# and only the keys below change. (Hydra 1.3 prints a UserWarning "... is validated against
# ConfigStore schema with the same name"; that is expected. A `defaults: [joblib]` entry here
# would refer to this very file and recurse.)
_target_: hydra_plugins.hydra_joblib_launcher.joblib_launcher.JoblibLauncher

# Jobs running at once. Each job is a JAX process that compiles its own functions and uses
# several threads, so about the number of cores (or cores / 2) is a sensible ceiling; 2 suits
# a 2-core machine. -1: one per CPU.
n_jobs: 2
# > 0: joblib prints progress messages.
verbose: 0
