#!/usr/bin/env bash
# Interleaved rounds: ours (bf16 / fp32) and PyTorch (bf16 autocast + channels_last / fp32), dense
# SDC forward at 620x375 and one SDC / Tiny training step at batch 32. Prints one JSON line per run.
#   bash bench/bf16_rounds.sh [ROUNDS] [PYTHON]
set -euo pipefail
cd "$(dirname "$0")/.."
rounds="${1:-3}"
py="${2:-$HOME/.cache/sdc-bench-venv/bin/python}"
sdc="${SDC_BIN:-./target/release/sdc}"
for r in $(seq "$rounds"); do
  echo "# round $r"
  "$sdc" bench descriptor --descriptor sdc --width 620 --height 375 --repeat 3 --json 2>/dev/null
  "$py" bench/torch_sdc.py --descriptor sdc --width 620 --height 375 --threads 2 --repeat 3 --bf16 --json
  "$sdc" bench descriptor --descriptor sdc --width 620 --height 375 --repeat 3 --precision fp32 --json 2>/dev/null
  "$py" bench/torch_sdc.py --descriptor sdc --width 620 --height 375 --threads 2 --repeat 3 --json
  for p in sdc tiny; do
    "$sdc" bench train-step --preset $p --batch 32 --repeat 3 --json
    "$py" bench/torch_train_step.py --preset $p --batch 32 --threads 2 --repeat 3 --bf16 --json
  done
done
