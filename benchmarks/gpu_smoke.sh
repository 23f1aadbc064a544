#!/usr/bin/env bash
# GPU smoke test: on a machine with a CUDA GPU, collect a few image demos, train the paper_image
# preset (ResNet18 x 2 cameras, UNet 512/1024/2048, batch 128) for a few minutes, and print
# steps/s and peak GPU memory. One prepared script, so a short GPU loan is enough.
#
#   bash benchmarks/gpu_smoke.sh            # env: TASK, DEMOS, STEPS, BATCH, WORKERS, OUT
set -euo pipefail
cd "$(dirname "$0")/.."
TASK=${TASK:-table_cleanup}
DEMOS=${DEMOS:-8}
STEPS=${STEPS:-200}
BATCH=${BATCH:-128}
WORKERS=${WORKERS:-8}
OUT=${OUT:-/tmp/moedp-gpu-smoke}
export MUJOCO_GL=${MUJOCO_GL:-egl}

make .venv/.installed >/dev/null
PY=.venv/bin/python
$PY - <<'PYEOF'
import torch
assert torch.cuda.is_available(), "no CUDA device visible to torch"
print("device:", torch.cuda.get_device_name(0), "| torch", torch.__version__)
PYEOF
rm -rf "$OUT" && mkdir -p "$OUT"
start=$(date +%s)
.venv/bin/moedp collect --task "$TASK" --episodes "$DEMOS" --observations image --workers "$WORKERS" \
    --out "$OUT/demos.hdf5"
echo "collected $DEMOS image demos in $(( $(date +%s) - start )) s"
start=$(date +%s)
.venv/bin/moedp train --task "$TASK" --dataset "$OUT/demos.hdf5" --preset paper_image --out "$OUT/run" \
    --max-train-steps "$STEPS" --set optim.batch_size="$BATCH" --set eval.every_epochs=0 --set log.every_steps=25 \
    --set data.num_workers=4 --set log.checkpoint_every_steps=100000
echo "trained $STEPS steps in $(( $(date +%s) - start )) s (includes start-up and data loading)"
$PY - "$OUT/run/metrics.jsonl" "$BATCH" <<'PYEOF'
import json, sys
rows = [json.loads(l) for l in open(sys.argv[1]) if "train/samples_per_s" in l]
steady = rows[1:] or rows  # the first window includes CUDA warm-up
sps = sum(r["train/samples_per_s"] for r in steady) / len(steady)
print(f"paper_image: {sps / int(sys.argv[2]):.2f} steps/s at batch {sys.argv[2]} ({sps:.0f} samples/s), "
      f"peak GPU memory {max(r.get('train/peak_gpu_memory_gb', 0) for r in rows):.1f} GiB, "
      f"last loss {rows[-1]['train/loss']:.4f}")
PYEOF
