"""The Hydra experiments: scripts run as `python experiments/<name>.py` (configs in conf/), and
the modules they share (`config`, `common`, ...), imported as `from experiments import config`."""
