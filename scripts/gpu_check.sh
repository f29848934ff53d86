#!/usr/bin/env bash
# The GPU check, offline, in at most ~7 minutes: on a CUDA machine with Python 3.12 and its own
# torch, installs the wheels that scripts/gpu_bundle.py put in .whl/ (no index, no network), then
# runs in stages, each under its own timeout (together 7 minutes), printing PASS, FAIL or SKIP with the reason:
#   (i) imports, CUDA, SAPIEN's CUDA render device, PhysX's GPU library;
#   (ii) smoke tests on CUDA; (iii) tests/test_gpu.py; (iv) benchmarks.
# Rows go to results/bench/gpu/ as they are written (check.csv: one per stage), and to $OUT too
# where it is set (the device tool's return folder).
#   bash scripts/gpu_check.sh            (PY: the interpreter with CUDA torch, default python3)
# DEVICE=cpu rehearses every stage on a machine without a GPU, at CPU-sized batches, into
# RESULTS, each stage's limit times LIMIT_SCALE (scripts/gpu_rehearsal.sh runs it on a stand-in of
# the GPU machine's Python).
set -uo pipefail
cd "$(dirname "$0")/.."
ROOT=$PWD
PY=${PY:-python3}
BUNDLE=${BUNDLE:-$ROOT/.whl}
SITE=${SITE:-/tmp/ddpp_site}
DEVICE=${DEVICE:-cuda}
case $DEVICE in
  cuda) REACH_ENVS="1 1024 16384 65536" CLOTH_ENVS="1 16 256 1024 4096" LEARNER="" POPULATION="1 16 64 256" ;;
  cpu) REACH_ENVS="1 1024" CLOTH_ENVS="1 16" LEARNER="--steps 10 --repeats 2" POPULATION="1 2" ;;
  *) echo "DEVICE must be cuda or cpu, not '$DEVICE'" >&2; exit 2 ;;
esac
[[ $DEVICE == cuda ]] && RESULTS=${RESULTS:-results/bench/gpu} || RESULTS=${RESULTS:-results/bench/gpu_rehearsal}
LIMIT_SCALE=${LIMIT_SCALE:-1}  # the rehearsal's: a 2-core CPU runs the stages slower than the GPU machine
[[ $LIMIT_SCALE =~ ^[1-9][0-9]*$ ]] || { echo "LIMIT_SCALE must be a positive integer, not '$LIMIT_SCALE'" >&2; exit 2; }
mkdir -p "$RESULTS"
LOG=$RESULTS/gpu_check.log
exec > >(tee "$LOG") 2>&1
TEE=${!:-}  # tee's pid (bash >= 4.4)
export PYTHONUNBUFFERED=1 PYTHONPATH="$ROOT:$SITE${PYTHONPATH:+:$PYTHONPATH}"
export XDG_RUNTIME_DIR=${XDG_RUNTIME_DIR:-/tmp/runtime-$(id -u)}
mkdir -p "$XDG_RUNTIME_DIR" && chmod 700 "$XDG_RUNTIME_DIR"
NVIDIA_ICD=/usr/local/nvidia/share/vulkan/icd.d/nvidia_icd.json  # where the lent machines keep it
[[ -z "${VK_DRIVER_FILES:-}" && -f $NVIDIA_ICD ]] && export VK_DRIVER_FILES=$NVIDIA_ICD
CHECK=$RESULTS/check.csv
code=$(git rev-parse --short HEAD 2>/dev/null) && { git diff --quiet HEAD -- . ':!results' || code+=-dirty; } || code="unknown (no git)"
echo "gpu_check at $code on $(uname -n): $(nproc) CPUs, $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | xargs), DEVICE=$DEVICE"
echo "stage,status,seconds,detail" > "$CHECK"

# record NAME RC OUTPUT START LIMIT: the row of a command that exited RC after starting at START
# (0 PASS, 3 SKIP, else FAIL; the detail is the output's last line, or the timeout).
record() {
  local name=$1 rc=$2 out=$3 start=$4 limit=$5 status detail
  case $rc in 0) status=PASS ;; 3) status=SKIP ;; 124|137) status=FAIL; out="$out
timed out after ${limit}s" ;; *) status=FAIL ;; esac
  detail=$(echo "$out" | tail -n 1 | tr -d '\r' | tr ',' ';' | cut -c1-200)
  echo "$status $name: $detail"
  echo "$name,$status,$((SECONDS - start)),$detail" >> "$CHECK"
  [[ -n "${OUT:-}" ]] && cp "$RESULTS"/*.csv "$RESULTS"/*.log "$OUT"/ 2>/dev/null
  return 0
}

# stage NAME SECONDS CMD...: CMD under its time limit, then its row (the command's last line says
# why where it exits 3, SKIP).
stage() {
  local name=$1 limit=$(( $2 * LIMIT_SCALE )); shift 2
  local start=$SECONDS out rc
  echo "=== $name (at most ${limit}s)"
  out=$(timeout --kill-after=10 "$limit" "$@" 2>&1); rc=$?
  echo "$out" | tail -n 40
  record "$name" $rc "$out" $start $limit
}

# pytest, with a run whose every test skipped reported as SKIP (pytest says 0 for it)
export PYTEST_STAGE='out=$("$0" -m pytest -q -p no:cacheprovider -rs "$@" 2>&1); rc=$?; echo "$out"
  [[ $rc -eq 0 ]] && ! grep -q " passed" <<<"$out" && exit 3; exit $rc'
stage install 25 bash -c '[[ -f $1/requirements.txt ]] || { echo "no bundle at $1: run scripts/gpu_bundle.py on a machine with PyPI"; exit 1; }
  "$0" -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --upgrade --target "$2" "$1"/*.whl \
    && echo "installed $(ls "$1"/*.whl | wc -l) wheels into $2"' "$PY" "$BUNDLE" "$SITE"
stage environment 20 "$PY" - "$DEVICE" <<'EOF'
import sys
import numpy
import torch
kind = sys.argv[1]
assert kind == "cpu" or torch.cuda.is_available(), "torch sees no CUDA device"
name = torch.cuda.get_device_name() if kind == "cuda" else "the CPU (a rehearsal)"
print(f"python {sys.version.split()[0]}, torch {torch.__version__}, numpy {numpy.__version__}, {name}")
import gymnasium, mani_skill, pytorch_kinematics, sapien, tyro  # noqa: F401
import sapien.render
from ddpp_bench.task_env import physx_gpu_library
device = sapien.Device(kind)
sapien.render.RenderSystem(device)
print(f"sapien {sapien.__version__} renders on {device}; mani_skill {mani_skill.__version__}")
library = physx_gpu_library()
print(f"PhysX GPU library {'present' if library.exists() else 'absent'} at {library}")
EOF

# The CPU simulation's cloth compiles with TorchInductor on its first action (about a minute
# on a fresh 2-core machine): one action in the background fills inductor's on-disk cache while
# the next stages run, for the cloth stages after them to load (one still compiling then compiles
# alongside). It has ended, or timed out, before the benchmarks, which it would disturb.
WARMUP_LIMIT=$(( 150 * LIMIT_SCALE )) WARMUP_START=$SECONDS
timeout "$WARMUP_LIMIT" "$PY" -m ddpp_bench.bench env --task FlipCloth-v0 --sim-backend cpu --num-envs 1 --steps 1 \
  --repeats 1 --anchor none --out-dir "$(mktemp -d)" > "$RESULTS/cloth_warmup.log" 2>&1 &
WARMUP=$!

stage kinematics_cuda 25 bash -c "$PYTEST_STAGE" "$PY" tests/test_gpu.py -k kinematics
stage run_and_evaluate_cuda 50 bash -c '
  set -e; out=$(mktemp -d)
  "$0" -m ddpp_bench.run --task PlanarReach6-v1 --algo duel_ddpp --iterations 1 --device "$1" --sim-backend cpu --out-root "$out"
  "$0" -m ddpp_bench.evaluate --run "$out"/PlanarReach6-v1/duel_ddpp/seed_0 --episodes 1' "$PY" "$DEVICE"
stage cloth_cuda_agent_cpu_sim 45 bash -c "$PYTEST_STAGE" "$PY" tests/test_gpu.py -k cuda_agent
# exits 0 where PhysX's GPU library is installed, 3 where not
export PHYSX_GPU='from ddpp_bench.task_env import physx_gpu_library as p; import sys; sys.exit(0 if p().exists() else 3)'
stage test_gpu 50 bash -c 'bash -c "$PYTEST_STAGE" "$0" tests/test_gpu.py -k "not kinematics and not cuda_agent" || exit $?
  "$0" -c "$PHYSX_GPU" || echo "passed; the gpu_sim cases skipped: no PhysX GPU library"' "$PY"

wait $WARMUP; record cloth_warmup $? "$(cat "$RESULTS/cloth_warmup.log")" $WARMUP_START $WARMUP_LIMIT

stage reach_torch_path 25 "$PY" -m ddpp_bench.bench env --task PlanarReach6-v1 --sim-backend torch \
  --num-envs $REACH_ENVS --steps 20 --repeats 3 --out-dir "$RESULTS"
stage bench_learner 30 "$PY" -m ddpp_bench.bench learner --device "$DEVICE" --algos duel_ddpp dqn $LEARNER \
  --out-dir "$RESULTS"
stage bench_cloth 40 "$PY" -m ddpp_bench.bench cloth --device "$DEVICE" --envs $CLOTH_ENVS --reps 3 \
  --out "$RESULTS/cloth_$DEVICE.csv"
stage bench_render 35 "$PY" -m ddpp_bench.bench env --task FlipCloth-v0 --sim-backend cpu --num-envs 1 --steps 5 --repeats 3 \
  --anchor none --out-dir "$RESULTS"
# whether compiling the network or bf16 pays (one network: its compile is what takes the time)
stage bench_learner_variants 25 "$PY" -m ddpp_bench.bench learner --device "$DEVICE" --algos dqn $LEARNER \
  --roof-variants compiled bf16 --out-dir "$RESULTS"
# K DDPP seeds as one population learner (the torch path of the reaching task): its cost over one seed's
stage bench_population 30 "$PY" -m ddpp_bench.bench population --device "$DEVICE" --algos ddpp --learners population \
  --seeds $POPULATION --iterations 1 --out-dir "$RESULTS"
stage bench_gpu_sim 20 bash -c '"$0" -c "$PHYSX_GPU" || { echo "ManiSkill GPU simulation: no PhysX GPU library, nothing to time"; exit 3; }
  "$0" -m ddpp_bench.bench env --task PlanarReach6-v1 --sim-backend gpu --num-envs 64 1024 --steps 50 --repeats 3 \
    --out-dir "$1"' "$PY" "$RESULTS"
echo "=== summary"
cat "$CHECK"
exec >&- 2>&-; [[ -n $TEE ]] && wait "$TEE"  # the log complete before it is copied
[[ -n "${OUT:-}" ]] && cp "$RESULTS"/*.csv "$RESULTS"/*.log "$OUT"/ 2>/dev/null
exit 0
