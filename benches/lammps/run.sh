#!/usr/bin/env bash
# Run the LAMMPS reference benchmark (in.glass_200kPa) and print one line per
# case:
#   lammps N=8000 ranks=1 Z=5.80 p=2.00e5 us_per_particle_step=0.180
#
# Needs the Debian package:  apt-get install -y lammps   (binary: lmp)
#
# Environment knobs (all optional):
#   LMP      LAMMPS binary                        (default: lmp)
#   NS       particle counts                      (default: "8000 1000")
#   RANKS    MPI rank counts                      (default: "1 2")
#   STEPS    length of the timed segment          (default: 2000)
#   REPEAT   timed runs per case, best is kept    (default: 2)
#   WORKDIR  where restart files and logs go      (default: /tmp/shearband_lammps)
#   PREP_NP  MPI ranks used for the preparation   (default: 2)
#
# The packing for each N is prepared once (about 2.5 min for N=8000 on two
# cores) and cached as $WORKDIR/glass_N<N>.restart; delete it to rebuild.
set -euo pipefail

HERE="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
DECK="$HERE/in.glass_200kPa"
LMP="${LMP:-lmp}"
NS="${NS:-8000 1000}"
RANKS="${RANKS:-1 2}"
STEPS="${STEPS:-2000}"
REPEAT="${REPEAT:-2}"
WORKDIR="${WORKDIR:-/tmp/shearband_lammps}"
PREP_NP="${PREP_NP:-2}"
export OMP_NUM_THREADS=1

command -v "$LMP" >/dev/null || { echo "run.sh: '$LMP' not found (apt-get install -y lammps)" >&2; exit 1; }

MPIRUN=(mpirun --bind-to none)
if [ "$(id -u)" = 0 ]; then MPIRUN+=(--allow-run-as-root); fi

launch() {   # launch NP ARGS... : run LAMMPS on NP ranks (1 = no mpirun)
    local np="$1"; shift
    if [ "$np" = 1 ]; then "$LMP" "$@"; else "${MPIRUN[@]}" -np "$np" "$LMP" "$@"; fi
}

mkdir -p "$WORKDIR"
cd "$WORKDIR"

for N in $NS; do
    rfile="$WORKDIR/glass_N${N}.restart"
    if [ ! -s "$rfile" ]; then
        echo "# preparing the N=$N packing on $PREP_NP rank(s) -> $rfile" >&2
        launch "$PREP_NP" -in "$DECK" -var N "$N" -var prep 1 -var steps "$STEPS" \
            -var rfile "$rfile" -log "$WORKDIR/log.prep_N$N" -screen none
    fi
    for np in $RANKS; do
        best=""; line=""
        for rep in $(seq 1 "$REPEAT"); do
            log="$WORKDIR/log.time_N${N}_np${np}_r${rep}"
            launch "$np" -in "$DECK" -var N "$N" -var prep 0 -var steps "$STEPS" \
                -var rfile "$rfile" -log "$log" -screen none
            # last "Loop time of T on P procs for S steps with A atoms" = timed segment
            read -r t atoms steps < <(awk '/^Loop time of/ {t=$4; s=$9; a=$12} END {print t, a, s}' "$log")
            bench=$(grep '^BENCH' "$log" | tail -n1)
            us=$(awk -v t="$t" -v a="$atoms" -v s="$steps" 'BEGIN {printf "%.4f", t/(a*s)*1e6}')
            if [ -z "$best" ] || awk -v u="$us" -v b="$best" 'BEGIN {exit !(u < b)}'; then
                best="$us"; line="$bench"
            fi
        done
        Z=$(sed -n 's/.* Z=\([^ ]*\).*/\1/p' <<<"$line")
        p=$(sed -n 's/.* p=\([^ ]*\).*/\1/p' <<<"$line")
        pfmt=$(awk -v p="$p" 'BEGIN {s=sprintf("%.2e", p); sub(/e\+0*/, "e", s); print s}')
        echo "lammps N=$atoms ranks=$np Z=$Z p=$pfmt us_per_particle_step=$best"
    done
done
