#!/usr/bin/env bash
# The paper's threshold trade-off (SOLVR, Fig. "dual thresholds"): the same `small` network trained
# with one positive threshold for both losses (EgoNN's way) at several α, and with the dual
# thresholds (α_pr 0.3, α_reg 0.1); each evaluated on the demo town (seed 7, never trained on):
# Recall@1 (5 m) against Comprehensive registration accuracy.
#
#   scripts/threshold-tradeoff.sh            # 16 epochs each (~20 min per training on 2 cores)
#   EPOCHS=4 scripts/threshold-tradeoff.sh   # a quick look
#
# Output: target/tradeoff/table.md (and each run's train summary and demo report beside it).
set -euo pipefail
cd "$(dirname "$0")/.."
epochs=${EPOCHS:-16}
out=target/tradeoff
mkdir -p "$out"
cargo build --release -p solvr
bin=target/release/solvr
rows=()
for t in dual ${THRESHOLDS:-0.1 0.2 0.3}; do
  extra=()
  [ "$t" != dual ] && extra=(--single-threshold "$t")
  echo "== training: $t" >&2
  "$bin" train --config configs/train-sim-shared.toml --epochs "$epochs" --out "$out/$t" "${extra[@]}" >&2
  echo "== evaluating: $t" >&2
  "$bin" demo --descriptors learned --model "$out/$t/model.safetensors" --out "$out/$t/demo" --json \
    | grep '^{' | tail -1 > "$out/$t/demo.json"
  rows+=("$t")
done
python3 - "$out" "${rows[@]}" <<'PY'
import json, sys
out, rows = sys.argv[1], sys.argv[2:]
lines = ["| positives | R@1 5 m | R@1 20 m | Top-1 acc | Comprehensive acc |", "|---|---|---|---|---|"]
for t in rows:
    r = json.load(open(f"{out}/{t}/demo.json"))
    name = "dual (α_pr 0.3, α_reg 0.1)" if t == "dual" else f"single α = {t}"
    pct = lambda v: "–" if v is None else f"{100 * v:.1f} %"
    lines.append(f"| {name} | {pct(r['recall']['r1_5m'])} | {pct(r['recall']['r1_20m'])} | "
                 f"{pct(r['top1']['acc'])} | {pct(r['comprehensive']['acc'])} |")
open(f"{out}/table.md", "w").write("\n".join(lines) + "\n")
print("\n".join(lines))
PY
