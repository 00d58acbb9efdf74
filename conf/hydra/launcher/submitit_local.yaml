# A multirun through submitit on this machine: each job is a separate Python process started by
# submitit as it would be on a cluster, without a scheduler, which makes it the dry run of
# hydra/launcher=submitit_slurm. The jobs run in parallel and write to the usual job folders
# <sweep dir>/<num>/; submitit keeps its pickles and each job's stdout/stderr in
# `submitit_folder`.
#   python experiments/track.py -m hydra/launcher=submitit_local \
#       controller.horizon=10,20 current=none,paper
# submitit unpickles the job in a fresh interpreter, which imports the `experiments` package
# (experiments.config, experiments.common) from the editable install (pip install -e .).
# Needs the plugin: pip install -e '.[cluster]' (hydra-submitit-launcher).
#
# This file has the plugin's own name, so Hydra validates it against the plugin's structured
# config (hydra_plugins/hydra_submitit_launcher/config.py: LocalQueueConf, every key with its
# default) and only the keys below change. Hydra 1.3 then prints a UserWarning "... is
# validated against ConfigStore schema with the same name": expected and harmless. (A
# `defaults: [submitit_local]` entry here would name this very file and recurse.)
_target_: hydra_plugins.hydra_submitit_launcher.submitit_launcher.LocalLauncher

submitit_folder: ${hydra.sweep.dir}/.submitit/%j   # submitit's files, one folder per job id
timeout_min: 60    # a job still running after this is killed [minutes]
# GPUs per job: the local executor sets CUDA_VISIBLE_DEVICES to the first N GPUs, so 0 (or
# null) hides every GPU from the jobs (JAX then runs on the CPU).
gpus_per_node: 0
