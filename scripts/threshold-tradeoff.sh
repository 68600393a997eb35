#!/usr/bin/env bash
# The paper's threshold trade-off (SOLVR, Fig. "dual thresholds"): the same `small` network trained
# with one positive threshold for both losses (EgoNN's way) at several α, and with the dual
# thresholds (α_pr 0.3, α_reg 0.1); each evaluated on the demo town (seed 7, never trained on):
# Recall@1 against Comprehensive registration accuracy (learned keypoints, spectral), and the
# keypoint probe's registrations on town 201 (each submap against its nearest scan, with the 128
# keypoints and with all keypoints and 8 candidates each), which move while the cross-drive
# registration still reads 0 %.
#
#   scripts/threshold-tradeoff.sh            # 16 epochs each (~25 s per epoch on one core)
#   EPOCHS=4 scripts/threshold-tradeoff.sh   # a quick look
#   THRESHOLDS="0.1 0.3 0.5" scripts/threshold-tradeoff.sh
#
# One thread by default (RAYON_NUM_THREADS / CANDLE_NUM_THREADS), as the committed training: the
# weights are then the same on every run, and the other core stays free. A run whose report
# exists is not redone, so an interrupted script continues where it stopped.
#
# Output: target/tradeoff/eEPOCHS/table.md (and each run's train summary, demo report and probe
# output beside it).
set -euo pipefail
cd "$(dirname "$0")/.."
epochs=${EPOCHS:-16}
export RAYON_NUM_THREADS=${RAYON_NUM_THREADS:-1} CANDLE_NUM_THREADS=${CANDLE_NUM_THREADS:-1}
out=target/tradeoff/e$epochs
mkdir -p "$out"
cargo build --release -p solvr
cargo build --release -p solvr-train --example keypoint_probe
bin=target/release/solvr
probe=target/release/examples/keypoint_probe
rows=()
for t in dual ${THRESHOLDS:-0.1 0.2 0.3}; do
  rows+=("$t")
  w="$out/$t/model.safetensors"
  extra=()
  [ "$t" != dual ] && extra=(--single-threshold "$t")
  if [ ! -s "$out/$t/summary.json" ]; then
    echo "== training: $t" >&2
    "$bin" train --config configs/train-sim-shared.toml --epochs "$epochs" --out "$out/$t" --resume "${extra[@]}" >&2
  fi
  if [ ! -s "$out/$t/demo.json" ]; then
    echo "== evaluating: $t" >&2
    "$bin" demo --descriptors learned --model "$w" --out "$out/$t/demo" --json \
      | grep '^{' | tail -1 > "$out/$t/demo.tmp"
    mv "$out/$t/demo.tmp" "$out/$t/demo.json"
  fi
  [ -s "$out/$t/probe.txt" ] || "$probe" "$w" 201 > "$out/$t/probe.txt"
  [ -s "$out/$t/probe-all.txt" ] || KEYPOINTS=100000 TOPK=8 "$probe" "$w" 201 > "$out/$t/probe-all.txt"
done
python3 - "$out" "${rows[@]}" <<'PY'
import json, re, sys
out, rows = sys.argv[1], sys.argv[2:]
lines = ["| positives | R@1 5 m | R@1 20 m | R@5 20 m | Top-1 acc | Comprehensive acc | probe 128 kp | probe all kp, top 8 |",
         "|---|---|---|---|---|---|---|---|"]
for t in rows:
    r = json.load(open(f"{out}/{t}/demo.json"))
    name = "dual (α_pr 0.3, α_reg 0.1)" if t == "dual" else f"single α = {t}"
    pct = lambda v: "–" if v is None else f"{100 * v:.1f} %"
    def ok(f):
        m = re.search(r"spectral ok (\d+/\d+)", open(f"{out}/{t}/{f}").read())
        return m.group(1) if m else "–"
    lines.append(f"| {name} | {pct(r['recall']['r1_5m'])} | {pct(r['recall']['r1_20m'])} | "
                 f"{pct(r['recall']['r5_20m'])} | {pct(r['top1']['acc'])} | "
                 f"{pct(r['comprehensive']['acc'])} | {ok('probe.txt')} | {ok('probe-all.txt')} |")
open(f"{out}/table.md", "w").write("\n".join(lines) + "\n")
print("\n".join(lines))
PY
