#!/usr/bin/env bash
# The training, evaluation and prediction benchmarks on a CUDA GPU, as one short call that
# writes one JSON (issue 34, item 4).
#
#     bash bench/gpu.sh [OUT_DIR]          # default: $OUT if set, else bench/results/gpu
#
# Uses the GPU jax of the current environment when it sees a GPU; otherwise makes a venv
# (.venv-gpu) and installs jax[cuda12] at the version of constraints.txt (which needs the
# package registry). Then, with the same pinned versions:
#   bench/train_speed.py --epochs 2 --variants base,st_graph --sweep 4x3 --sweep-mode vmap
#   bench/eval_speed.py  --runs 3
#   bench/predict_speed.py --calls 200
# and merges their JSONs with nvidia-smi's view of the card into OUT_DIR/gpu.json.
# Untested on a GPU so far (no GPU was lent while it was written); on a CPU-only machine it
# stops with a message after the install step, exit code 3.
set -euo pipefail
cd "$(dirname "$0")/.."
out="${1:-${OUT:-bench/results/gpu}}"
mkdir -p "$out"

has_gpu() { "$1" -c 'import jax, sys; sys.exit(0 if jax.devices()[0].platform == "gpu" else 1)' \
    >/dev/null 2>&1; }

py="${KAGT_GPU_PYTHON:-python3}"  # KAGT_GPU_PYTHON: an interpreter whose jax sees the GPU
if [ -z "${KAGT_GPU_PYTHON:-}" ] && ! has_gpu "$py"; then
    jaxv=$(sed -n 's/^jax==//p' constraints.txt)
    [ -d .venv-gpu ] || python3 -m venv .venv-gpu
    py=.venv-gpu/bin/python
    "$py" -m pip install -q --upgrade pip
    # The library with its pinned versions, then the CUDA plugin of the same jax.
    "$py" -m pip install -q -c constraints.txt -e . \
        && "$py" -m pip install -q "jax[cuda12]==${jaxv}" \
        || { echo "bench/gpu.sh: could not install jax[cuda12]==${jaxv}" >&2; exit 2; }
fi
if ! has_gpu "$py"; then
    echo "bench/gpu.sh: jax sees no GPU here (jax.devices(): $("$py" -c 'import jax; print(jax.devices())' 2>&1 | tail -1))" >&2
    exit 3
fi

"$py" bench/train_speed.py --epochs 2 --variants base,st_graph --sweep 4x3 --sweep-mode vmap \
    --json "$out/train.json" | tee "$out/train.txt"
"$py" bench/eval_speed.py --runs 3 --json "$out/eval.json" | tee "$out/eval.txt"
"$py" bench/predict_speed.py --calls 200 --json "$out/predict.json" | tee "$out/predict.txt"

"$py" - "$out" <<'PY'
import json, subprocess, sys
from pathlib import Path

import jax

out = Path(sys.argv[1])
try:
    smi = subprocess.run(["nvidia-smi", "--query-gpu=name,memory.total,driver_version",
                          "--format=csv,noheader"], capture_output=True, text=True).stdout.strip()
except OSError:
    smi = "nvidia-smi not found"
merged = {"command": "bash bench/gpu.sh", "jax": jax.__version__,
          "devices": [str(d) for d in jax.devices()], "nvidia_smi": smi}
for name in ("train", "eval", "predict"):
    merged[name] = json.loads((out / f"{name}.json").read_text())
(out / "gpu.json").write_text(json.dumps(merged, indent=2) + "\n")
print(f"wrote {out / 'gpu.json'}")
PY
