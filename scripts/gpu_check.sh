#!/usr/bin/env bash
# The one prepared GPU check (issue 6): on a machine with a CUDA GPU, runs the GPU tests and
# the throughput benchmarks in under ~8 minutes and leaves the CSVs under runs/bench/.
#   bash scripts/gpu_check.sh            (after scripts/setup.sh)
# Output is also saved to runs/bench/gpu_check.log.
set -uo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-.venv/bin/python}
OUT=runs/bench
mkdir -p "$OUT"
exec > >(tee "$OUT/gpu_check.log") 2>&1
export PYTHONUNBUFFERED=1
nvidia-smi -L || { echo "no NVIDIA GPU: nothing to check"; exit 1; }
$PY -c "import torch; assert torch.cuda.is_available(), 'torch sees no CUDA device'; print(torch.cuda.get_device_name())" || exit 1
timeout 120 $PY -m pytest -q -m gpu tests/test_gpu.py
timeout 100 $PY -m ddpp_bench.bench env --task PlanarReach6-v1 --sim-backend gpu --num-envs 1 16 64 256 1024 --steps 100 --repeats 3
timeout 90 $PY -m ddpp_bench.bench env --task FlipCloth-v0 --sim-backend gpu --num-envs 1 16 64 256 --steps 10 --repeats 3 --anchor none
timeout 50 $PY -m ddpp_bench.bench learner --device cuda
timeout 90 $PY -m ddpp_bench.bench learner --device cuda --algos duel_ddpp dqn --roof-variants compiled bf16
timeout 60 $PY -m ddpp_bench.bench collect --task PlanarReach6-v1 --sim-backend gpu --num-envs 5 --repeats 5
ls -l "$OUT"
