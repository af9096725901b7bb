#!/usr/bin/env bash
# Triplet accuracy / AUC / robustness at 50 px per validation family of ../shared/data: the
# heuristic descriptors and the shipped Tiny, then a learned descriptor with given weights on
# the same triplets (same seed). The families and their held-out scenes are sdc train's
# default validation split (app/src/commands/train.rs, DEFAULT_VALIDATION).
#
# Usage: bench/family_triplets.sh [PRESET=WEIGHTS ...]   e.g.  tiny=/work/runs/tiny2 sdc=assets/weights/sdc
# Env: SDC (the binary, default target/release/sdc), DATA (default ../shared/data), N (triplets, 2000)
set -euo pipefail
SDC=${SDC:-${CARGO_TARGET_DIR:-target}/release/sdc}
DATA=$(cd "${DATA:-../shared/data}" && pwd)
N=${N:-2000}
TMP=$(mktemp -d)
trap 'rm -rf "$TMP"' EXIT
declare -A FAMILY=(
  [middlebury_stereo]="middlebury2003/teddy"
  [kitti]="kitti2012/000100 kitti2015/000007"
  [sintel]="sintel/cave_2"
  [middlebury_flow]="middlebury_flow/RubberWhale"
  [eth3d]="eth3d/playground"
  [flyingchairs]="flyingchairs/0000004"
  [flyingthings3d]="flyingthings3d/A-0032-0006"
)
for f in middlebury_stereo kitti sintel middlebury_flow eth3d flyingchairs flyingthings3d; do
  for s in ${FAMILY[$f]}; do
    mkdir -p "$TMP/$f/$(dirname "$s")"
    ln -s "$DATA/$s" "$TMP/$f/$s"
  done
  "$SDC" triplets --data "$TMP/$f" --count "$N" --descriptors census,brief,sift,daisy,sobel,tiny --json 2>/dev/null > "$TMP/$f.json"
  extra=()
  i=0
  for w in "$@"; do
    name=${w%%=*}
    i=$((i + 1))
    "$SDC" triplets --data "$TMP/$f" --count "$N" --descriptors "$name" --weights "$w" --json 2>/dev/null > "$TMP/$f.$i.json"
    extra+=("$TMP/$f.$i.json")
  done
  python3 - "$f" "$TMP/$f.json" "${extra[@]}" <<'PY'
import json, sys
family, base, *extra = sys.argv[1:]
rows = list(json.load(open(base))["descriptors"].items())
for path in extra:
    for k, v in json.load(open(path))["descriptors"].items():
        rows.append((k + "*" * (extra.index(path) + 1), v))
at = lambda v, r: dict(v["robustness_at"]).get(r, float("nan"))
print(family + ": " + " | ".join(f"{k} {v['accuracy']:.2f}/{v['auc']:.4f}/{at(v, 50):.1f}" for k, v in rows))
PY
done
echo "(accuracy % / AUC / robustness at 50 px %; *, **, ... = with the first, second, ... given weights)"
