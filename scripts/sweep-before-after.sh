#!/usr/bin/env bash
# Whole `rig sweep` commands of two builds of rig, in alternating blocks: the default scenario's
# sweep of 24 seeds at the 0.1 ms and the 1 ms plant step. Prints each block's wall times and, per
# step, the medians, ranges and the new/old ratio per block. Figures only (nothing asserted).
#
#   scripts/sweep-before-after.sh OLD_RIG NEW_RIG        # BLOCKS=7 JOBS=1 by default
#
# Build the older revision in a worktree with its own CARGO_TARGET_DIR (a shared target folder
# mixes the two revisions' workspace crates), then copy its `rig` out.
set -euo pipefail
cd "$(dirname "$0")/.."
old=$1 new=$2
blocks=${BLOCKS:-7} jobs=${JOBS:-1}
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
for step in 100000 1000000; do
    cat >"$work/s-$step.toml" <<EOF
name = "before-after"
base = "$PWD/scenarios/default.toml"
seeds = 24
[[axis]]
name = "step"
[[axis.values]]
name = "s$step"
[axis.values.set]
"plant.quadrotor.timing.step_ns" = $step
EOF
done
results=$work/times.txt
for b in $(seq 1 "$blocks"); do
    for step in 100000 1000000; do
        order="old new"
        [ $((b % 2)) = 0 ] && order="new old"
        for who in $order; do
            bin=$old
            [ "$who" = new ] && bin=$new
            rm -rf "$work/out"
            t0=$(date +%s.%N)
            "$bin" sweep "$work/s-$step.toml" --out "$work/out" --jobs "$jobs" >/dev/null 2>&1
            t1=$(date +%s.%N)
            echo "$b $step $who $(echo "$t1 - $t0" | bc)" | tee -a "$results"
        done
    done
done
python3 - "$results" "$jobs" <<'EOF'
import statistics, sys
rows = [l.split() for l in open(sys.argv[1])]
for step, label in (("100000", "0.1 ms"), ("1000000", "1 ms")):
    by = {}
    for b, s, who, t in rows:
        if s == step:
            by.setdefault(b, {})[who] = float(t)
    old = sorted(v["old"] for v in by.values())
    new = sorted(v["new"] for v in by.values())
    ratio = sorted(v["new"] / v["old"] for v in by.values())
    f = lambda v: f"{statistics.median(v):.3f} [{v[0]:.3f}, {v[-1]:.3f}]"
    print(f"step {label}, --jobs {sys.argv[2]}, {len(by)} blocks: old {f(old)} s, new {f(new)} s, new/old {f(ratio)}")
EOF
