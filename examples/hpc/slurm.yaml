# dask-jobqueue configuration for `rvegen sweep SWEEP.toml --out DIR --jobqueue slurm.yaml --jobs N`
# (docs/sweeps.md). Each batch job is one node's share: `processes` Dask workers of one
# thread each, every worker running one realisation at a time in its own rvegen process.
# Edit the partition, account, sizes and the environment line for your cluster; the
# sweep's folder (--out) must be on a file system the compute nodes share.
jobqueue:
  slurm:
    name: rvegen-worker
    cores: 16                   # CPUs a job asks for (--cpus-per-task)
    processes: 16               # Dask workers per job: one realisation per core
    memory: 64GiB               # per job; each worker may use memory / processes
    walltime: "04:00:00"        # a realisation in flight when a job ends is rescheduled
    queue: compute              # the partition (-p)
    account: null               # -A, if your site bills by account
    local-directory: $TMPDIR    # the workers' scratch space on the node
    log-directory: rvegen-worker-logs
    job-extra-directives: []    # e.g. ["--constraint=cpu", "--qos=normal"]
    job-script-prologue:        # runs before the worker starts: load rvegen's environment
      - source "$HOME/rvegen-venv/bin/activate"
    scheduler-options: {}       # e.g. {interface: ib0} for an InfiniBand scheduler address
