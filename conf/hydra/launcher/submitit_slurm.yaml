# A multirun on a Slurm cluster through submitit: one Slurm job (array task) per sweep point,
# submitted with sbatch from the login node; the command returns when every job has finished
# and each job writes to its own folder <sweep dir>/<num>/ on the shared file system.
#   python experiments/track.py -m hydra/launcher=submitit_slurm \
#       hydra.launcher.partition=cpu hydra.launcher.timeout_min=120 \
#       experiment=horizon_study
#   python experiments/collect.py outputs/multirun/track/<date>
# A Monte Carlo campaign, one array task per shard into one folder (docs/campaigns.md):
#   python experiments/monte_carlo.py -m hydra/launcher=submitit_slurm monte_carlo.shards=64 \
#       hydra.run.dir=<campaign> hydra.sweep.dir=<campaign>
# Try the same sweep first with hydra/launcher=submitit_local (same plugin, no scheduler).
# Each job unpickles the task in a fresh interpreter, which imports the `experiments` package
# (experiments.config, experiments.common) from the project's editable install: the nodes must
# run the same venv (see `setup` below) and see this checkout on the shared file system.
# Needs the plugin: pip install -e '.[cluster]' (hydra-submitit-launcher), installed in the
# environment the jobs will run in (the compute nodes run the same Python).
#
# The values below are PLACEHOLDERS: set them for your cluster, here or on the command line
# (hydra.launcher.<key>=...). `sinfo -s` lists the partitions and their time limits,
# `scontrol show partition <name>` a partition's limits; ask your admins for the account/qos.
# Every other key of the plugin keeps its default (see
# hydra_plugins/hydra_submitit_launcher/config.py: SlurmQueueConf); the file has the plugin's
# own name, so Hydra validates it against that structured config (Hydra 1.3 prints a
# UserWarning "... is validated against ConfigStore schema with the same name"; expected).
_target_: hydra_plugins.hydra_submitit_launcher.submitit_launcher.SlurmLauncher

submitit_folder: ${hydra.sweep.dir}/.submitit/%j   # sbatch scripts, stdout/stderr per job id

# --partition: the queue to submit to (null: the cluster's default partition).
partition: null
# --time [minutes]: the wall-clock limit of each job; must not exceed the partition's limit.
# A plain track.py run (the whole 327 s reference, N = 30, its four cases) took about 70 s on
# 2 CPU cores, and longer horizons cost more; give several times what a local run of the same
# point takes, since the queue kills a job at the limit (a short limit also queues faster).
timeout_min: 60
# --cpus-per-task: cores per job. JAX/XLA on CPU uses the cores it is given for compiling and
# for its thread pool; 2-4 is plenty for these small problems.
cpus_per_task: 2
# --gpus-per-node: null (none requested) for these CPU jobs; 1 to run JAX on a GPU, which also
# needs a CUDA jaxlib on the nodes (and no JAX_PLATFORMS=cpu).
gpus_per_node: null
# --mem [GB] per node (null: the partition's default). That track.py run peaked at about
# 0.6 GB resident.
mem_gb: 4
# Jobs of the array that may run at once.
array_parallelism: 64
# Often needed, left at the plugin's defaults (null) unless your cluster asks for them:
#   account: my_project      # --account, the allocation to charge
#   qos: normal              # --qos
#   constraint: null         # --constraint, node features
# Shell lines run in the sbatch script before the job starts, e.g. activating the venv:
#   setup: ["source /path/to/venv/bin/activate", "export JAX_PLATFORMS=cpu"]
setup: null
