#!/bin/bash
# SPDX-License-Identifier: Apache-2.0
# compare_ranks.sh MLID MPIEXEC NP TAG DIR ARGS...
# Runs `MLID ARGS` in DIR once as one process (--threads 1) and once as NP MPI ranks
# (`MPIEXEC -np NP`, --threads 2), with "@OUT@" in ARGS replaced by TAG-single and
# TAG-ranks, then compares every file the two runs wrote byte for byte (cmp) and checks
# that the ranked run's report says it ran on NP ranks.
set -euo pipefail
mlid=$1 mpiexec=$2 np=$3 tag=$4 dir=$5
shift 5
cd "$dir"
single=() ranks=()
for a in "$@"; do
  single+=("${a//@OUT@/$tag-single}")
  ranks+=("${a//@OUT@/$tag-ranks}")
done
rm -f "$tag"-single.* "$tag"-ranks.*
"$mlid" "${single[@]}" --threads 1 > "$tag-single.stdout" 2> "$tag-single.stderr"
# As root (CI containers) OpenMPI refuses to start without these.
export OMPI_ALLOW_RUN_AS_ROOT=1 OMPI_ALLOW_RUN_AS_ROOT_CONFIRM=1
"$mpiexec" -np "$np" --oversubscribe "$mlid" "${ranks[@]}" --threads 2 \
  > "$tag-ranks.stdout" 2> "$tag-ranks.stderr"
grep -q "× $np MPI ranks" "$tag-ranks.stdout" || {
  echo "the report of the $np-rank run does not say it ran on $np ranks:"
  cat "$tag-ranks.stdout" "$tag-ranks.stderr"
  exit 1
}
compared=0
for f in "$tag"-single.*; do
  case "$f" in *.stdout | *.stderr) continue ;; esac
  other="$tag-ranks.${f#"$tag"-single.}"
  cmp "$f" "$other"
  compared=$((compared + 1))
done
if [ "$compared" -eq 0 ]; then
  echo "no output files to compare"
  exit 1
fi
echo "$compared file(s) identical for 1 process and $np ranks"
