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
#   LIGGGHTS 1 = also time LIGGGHTS-PUBLIC (in.liggghts_timed) on the same
#            packing when a 'liggghts' binary is installed  (default: 1)
#   WAIT_IDLE 1 = before each timed run wait (up to 60 s) until the CPUs
#            are >= 95% idle; useful on a shared machine   (default: 1)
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
LIGGGHTS="${LIGGGHTS:-1}"
WAIT_IDLE="${WAIT_IDLE:-1}"
export OMP_NUM_THREADS=1

command -v "$LMP" >/dev/null || { echo "run.sh: '$LMP' not found (apt-get install -y lammps)" >&2; exit 1; }

MPIRUN=(mpirun --bind-to none)
if [ "$(id -u)" = 0 ]; then MPIRUN+=(--allow-run-as-root); fi

launch() {   # launch NP BINARY ARGS... : run on NP MPI ranks (1 = no mpirun)
    local np="$1"; shift
    if [ "$np" = 1 ]; then "$@"; else "${MPIRUN[@]}" -np "$np" "$@"; fi
}

cpu_idle_pct() {   # idle share of all CPUs over one second, from /proc/stat
    local a b c d e f g h t1 i1 t2 i2
    read -r _ a b c d e f g h _ < /proc/stat; t1=$((a+b+c+d+e+f+g+h)); i1=$((d+e))
    sleep 1
    read -r _ a b c d e f g h _ < /proc/stat; t2=$((a+b+c+d+e+f+g+h)); i2=$((d+e))
    echo $(( 100 * (i2 - i1) / (t2 - t1 + 1) ))
}
wait_idle() {
    [ "$WAIT_IDLE" = 1 ] || return 0
    local k
    for k in $(seq 1 60); do [ "$(cpu_idle_pct)" -ge 95 ] && return 0; done
    echo "# note: CPUs still busy after 60 s, timing anyway" >&2
    return 0
}

# time_case CODE NP LOGPREFIX ARGS... : REPEAT timed runs, prints the result line of the fastest
time_case() {
    local code="$1" np="$2" prefix="$3"; shift 3
    local best="" bline="" rep log t atoms steps us bench
    for rep in $(seq 1 "$REPEAT"); do
        log="${prefix}_r${rep}"
        wait_idle
        if [ "$code" = lammps ]; then
            launch "$np" "$LMP" -in "$DECK" "$@" -log "$log" -screen none
        else
            launch "$np" liggghts -in "$HERE/in.liggghts_timed" "$@" -log "$log" -screen none
        fi
        # last "Loop time of T on P procs for S steps with A atoms" = timed segment
        read -r t atoms steps < <(awk '/^Loop time of/ {t=$4; s=$9; a=$12} END {print t, a, s}' "$log")
        bench=$(grep '^BENCH' "$log" | tail -n1)
        us=$(awk -v t="$t" -v a="$atoms" -v s="$steps" 'BEGIN {printf "%.4f", t/(a*s)*1e6}')
        if [ -z "$best" ] || awk -v u="$us" -v b="$best" 'BEGIN {exit !(u < b)}'; then
            best="$us"; bline="$bench"
        fi
    done
    local Z p pfmt
    Z=$(sed -n 's/.* Z=\([^ ]*\).*/\1/p' <<<"$bline")
    p=$(sed -n 's/.* p=\([^ ]*\).*/\1/p' <<<"$bline")
    Z=$(awk -v z="$Z" 'BEGIN {printf "%.2f", z}')
    pfmt=$(awk -v p="$p" 'BEGIN {s=sprintf("%.2e", p); sub(/e\+0*/, "e", s); print s}')
    echo "$code N=$atoms ranks=$np Z=$Z p=$pfmt us_per_particle_step=$best"
}

mkdir -p "$WORKDIR"
cd "$WORKDIR"

have_lig=0
if [ "$LIGGGHTS" = 1 ] && command -v liggghts >/dev/null; then have_lig=1; fi

for N in $NS; do
    rfile="$WORKDIR/glass_N${N}.restart"
    dfile="$WORKDIR/glass_N${N}.data"
    if [ ! -s "$rfile" ]; then
        echo "# preparing the N=$N packing on $PREP_NP rank(s) -> $rfile" >&2
        launch "$PREP_NP" "$LMP" -in "$DECK" -var N "$N" -var prep 1 -var steps "$STEPS" \
            -var rfile "$rfile" -log "$WORKDIR/log.prep_N$N" -screen none
        rm -f "$dfile"
    fi
    if [ "$have_lig" = 1 ] && [ ! -s "$dfile" ]; then
        printf 'read_restart %s\nwrite_data %s\n' "$rfile" "$dfile" > "$WORKDIR/to_data.in"
        "$LMP" -in "$WORKDIR/to_data.in" -log none -screen none
    fi
    for np in $RANKS; do
        time_case lammps "$np" "$WORKDIR/log.time_N${N}_np${np}" \
            -var N "$N" -var prep 0 -var steps "$STEPS" -var rfile "$rfile"
        if [ "$have_lig" = 1 ]; then
            time_case liggghts "$np" "$WORKDIR/log.lig_N${N}_np${np}" \
                -var data "$dfile" -var steps "$STEPS"
        fi
    done
done
