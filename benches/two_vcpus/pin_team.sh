#!/bin/bash
# While a `shearband bench` runs, pin the team's helper thread to cpu 1 and
# every other thread of it to cpu 0, every 0.2 s (new rayon pools bring new
# threads): the experiment of docs/performance.md, 2026-12-22, on the
# bimodal two-thread runs. Start it right after the bench:
#   shearband bench --n 1000 --friction 0.5 --steps 20000 --threads 2 --rounds 6 & sleep 0.5; benches/two_vcpus/pin_team.sh
while P=$(pgrep -f "shearband bench" | head -1); [ -n "$P" ]; do
  ps -L -o tid=,comm= -p $P | while read tid comm; do
    if [[ $comm == shearband-team* ]]; then taskset -p -c 1 $tid >/dev/null 2>&1; else taskset -p -c 0 $tid >/dev/null 2>&1; fi
  done
  sleep 0.2
done
