#!/usr/bin/env bash
# Rounds of shearband's bench beside LAMMPS's on a two-vCPU machine, with
# the vCPUs' distance before and after each round (docs/performance.md):
#   benches/two_vcpus/campaign.sh 6 > /tmp/campaign.log
#   python3 benches/two_vcpus/campaign_summary.py /tmp/campaign.log
# Per round: the cache-line ping-pong, `shearband bench --rounds 2` at
# N = 8000 (2000 steps) and N = 1000 (20000 steps) on each path of ISAS
# (default avx2; e.g. ISAS="avx2 avx512" where the CPU has AVX-512), the
# twins at both N (examples/twin_timing.rs: what two threads could give
# at most, from two copies that share nothing, beside the team), then
# benches/lammps/run.sh at both N on 1 and 2 ranks. Needs release builds
# (target/release/shearband, target/release/examples/twin_timing), gcc and
# LAMMPS (`lmp`).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/../.."
ROUNDS="${1:-6}"
ISAS="${ISAS:-${SHEARBAND_ISA:-avx2}}"
STORE="${STORE:-/tmp/shearband_campaign_store}"
# the twins' packings, built on the first round
CACHE="${CACHE:-/tmp/shearband_campaign_cache}"
mkdir -p "$CACHE"
PINGPONG="$(mktemp -d)/pingpong"
gcc -O2 -pthread -o "$PINGPONG" benches/two_vcpus/pingpong.c
for r in $(seq 1 "$ROUNDS"); do
    echo "== round $r $(date +%T)"
    "$PINGPONG"
    for isa in $ISAS; do
        SHEARBAND_ISA="$isa" target/release/shearband bench --n 8000 --friction 0.5 \
            --steps 2000 --rounds 2 --store "$STORE" 2>&1 | grep -E "^bench|^summary"
        SHEARBAND_ISA="$isa" target/release/shearband bench --n 1000 --friction 0.5 \
            --steps 20000 --rounds 2 --store "$STORE" 2>&1 | grep -E "^bench|^summary"
        for n in 8000 1000; do
            SHEARBAND_ISA="$isa" target/release/examples/twin_timing "$n" "$CACHE/p$n.bin" \
                2>&1 | grep -E "^twin"
        done
    done
    NS="8000 1000" RANKS="1 2" REPEAT=1 LIGGGHTS=0 WAIT_IDLE=0 benches/lammps/run.sh 2>&1 |
        grep -E "^lammps"
    "$PINGPONG"
done
