#!/usr/bin/env bash
# SPDX-License-Identifier: MIT
# An example Slurm job: data-parallel tokenizer training, one process per node using all of its
# cores (docs/DISTRIBUTED.md says why one per node rather than one per core). Edit the
# #SBATCH lines, the paths and the samor options for your cluster; submit with
#   sbatch tools/slurm_train.sbatch
# The run directory, the samor binary and any --bvh folder must be on a filesystem every node
# sees. Requeued or resubmitted, the job resumes from the run's last checkpoint (with the same
# node count: --batch is part of the configuration a resume checks).
#SBATCH --job-name=samor-train
#SBATCH --nodes=8
#SBATCH --ntasks-per-node=1
#SBATCH --cpus-per-task=16
#SBATCH --time=12:00:00
#SBATCH --output=samor-train-%j.log
#SBATCH --requeue
set -euo pipefail

samor="${SAMOR:-$PWD/build/release/examples/samor}"
run="${RUN:-$PWD/runs/cluster}"
# 8 windows per process: the batch is the whole job's (docs/DISTRIBUTED.md, weak scaling).
batch=$(( 8 * SLURM_NTASKS ))
resume=()
[[ -f "$run/checkpoint.safetensors" ]] && resume=(--resume)

# srun starts one samor per task (PMIx or PMI2, whichever the cluster's MPI was built for);
# `mpirun "$samor" ...` inside the allocation works as well with Open MPI.
srun --cpu-bind=cores "$samor" train --out "$run" --config small --batch "$batch" --steps 100000 \
  --threads "$SLURM_CPUS_PER_TASK" --checkpoint-every 500 "${resume[@]}"
