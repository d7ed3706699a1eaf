#!/usr/bin/env bash
# DED on whatever device this machine has: a few hundred training steps and the 150-agent latency.
#
#   bash benchmarks/gpu_check.sh [--steps 300] [--precision bf16-mixed] [--out FILE.json]
#
# Needs: Python >= 3.10 with torch (>= 2.6), lightning, torchmetrics, numpy, pandas, pyarrow, scipy and
# omegaconf importable (`pip install -e .` gives them all; on a machine without network, carry the
# missing wheels, e.g. omegaconf and antlr4-python3-runtime). No data file, no simulator, no network:
# the recording is synthetic. Runs from the repository's root or anywhere (it finds src/ beside it).
# One GPU machine: 300 steps take well under 5 minutes; the JSON lands in --out (default
# benchmarks/out/gpu-check.json).
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
python="${PYTHON:-python3}"
missing=$("$python" - <<'PY'
import importlib.util
need = ["torch", "lightning", "torchmetrics", "numpy", "pandas", "pyarrow", "scipy", "omegaconf"]
print(" ".join(n for n in need if importlib.util.find_spec(n) is None))
PY
)
if [ -n "$missing" ]; then
  echo "gpu_check: missing Python packages: $missing (pip install them, or carry their wheels)" >&2
  exit 2
fi
export PYTHONPATH="$here/src${PYTHONPATH:+:$PYTHONPATH}"
export PYTHONUNBUFFERED=1
exec "$python" "$here/benchmarks/gpu_check.py" "$@"
