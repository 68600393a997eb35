#!/usr/bin/env bash
# Place recognition on simulated towns never used in training, pooled over the towns: the
# learned descriptors of WEIGHTS against ScanContext on the same submaps and scans (each town's
# query drive is separate from its mapping drive, as in `solvr demo`).
#
#   scripts/unseen-towns.sh [WEIGHTS] [SEED...]     # defaults: the committed weights; 7 11 12 13
#   DESCRIPTORS=learned scripts/unseen-towns.sh …   # skip the ScanContext runs
#   WINDOW=7 scripts/unseen-towns.sh …              # submaps of 7 partials (demo --window)
#
# One `solvr demo` per town and descriptor (~2-3 min each on one thread). Output: a Markdown table
# on stdout; each run's report under target/unseen-towns/.
set -euo pipefail
cd "$(dirname "$0")/.."
weights=${1:-weights/solvr-small.safetensors}
shift || true
seeds=("$@")
[ ${#seeds[@]} -eq 0 ] && seeds=(7 11 12 13)
out=target/unseen-towns/$(basename "$weights" .safetensors)${WINDOW:+-w$WINDOW}
mkdir -p "$out"
cargo build --release -p solvr >&2
for d in ${DESCRIPTORS:-learned scancontext}; do
  for s in "${seeds[@]}"; do
    f="$out/$d-$s.json"
    [ -s "$f" ] && continue
    echo "== $d, town $s" >&2
    target/release/solvr demo --seed "$s" --descriptors "$d" --model "$weights" \
      --registration csm ${WINDOW:+--window "$WINDOW"} --out "$out/$d-$s" --json | grep '^{' | tail -1 > "$f.tmp"
    mv "$f.tmp" "$f"
  done
done
python3 - "$out" "${seeds[@]}" <<'PY'
import json, os, sys
out, seeds = sys.argv[1], sys.argv[2:]
print(f"| descriptors | towns | R@1 5 m | R@5 5 m | R@1 20 m | R@5 20 m |")
print("|---|---|---|---|---|---|")
for d in ["learned", "scancontext"]:
    files = [f"{out}/{d}-{s}.json" for s in seeds]
    if not all(os.path.exists(f) for f in files):
        continue
    h = dict.fromkeys(["r1_5m", "r5_5m", "r1_20m", "r5_20m"], 0)
    n = {"5m": 0, "20m": 0}
    for f in files:
        r = json.load(open(f))["recall"]
        for r_ in n:
            n[r_] += r[f"evaluated_{r_}"]
        for k in h:
            h[k] += round(r[k] * r[f"evaluated_{k.split('_')[1]}"])
    cell = lambda k: f"{100 * h[k] / max(1, n[k.split('_')[1]]):.1f} % ({h[k]}/{n[k.split('_')[1]]})"
    print(f"| {d} | {' '.join(seeds)} | {cell('r1_5m')} | {cell('r5_5m')} | {cell('r1_20m')} | {cell('r5_20m')} |")
PY
