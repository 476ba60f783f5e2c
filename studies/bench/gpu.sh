#!/usr/bin/env bash
# Benchmark and a 1e5-landing study on one GPU, in one prepared script (under 10 minutes on an
# H100/H200 is the aim).
#
#   bash studies/bench/gpu.sh prepare          # here, with network: solver wheels and gains
#   bash studies/bench/gpu.sh run OUT          # on the GPU machine (JAX with CUDA installed)
#
# prepare: downloads the wheels the GPU image lacks (cvxpy and its solvers, for Python 3.12)
# into .gpu/wheels and fills a gains cache .gpu/gains with the study's gains, so the GPU run
# loads certified gains instead of solving LMIs.  .gpu/ is git-ignored: carry it to the GPU.
# run: the throughput of the loop variants against batch size up to 1e6
# (studies/bench/gpu.py -> OUT/gpu_bench.json), then studies/bench/gpu_study.toml, 1e5 landings
# of 20 s with the runway-robust loop (OUT/study/, its log in OUT/study.log).
set -euo pipefail
cd "$(dirname "$0")/../.."
case "${1:-}" in
  prepare)
    mkdir -p .gpu/wheels .gpu/gains
    # cvxpy and the solvers it imports, without their numpy / scipy (the image has them) and
    # without SCS (56 MB; Clarabel solves every LMI here): about 22 MB to carry
    python3 -m pip download -q --no-deps --only-binary=:all: --python-version 3.12 \
      --implementation cp --platform manylinux_2_28_x86_64 --platform manylinux_2_17_x86_64 \
      --platform manylinux2014_x86_64 -d .gpu/wheels cvxpy==1.9.4 clarabel==0.11.1 \
      osqp==1.1.3 qdldl==0.1.9.post1 highspy==1.16.1 sparsediffpy==0.10.0 cffi==2.1.1 \
      pycparser==3.12 flatbuffers==26.12.11
    EABS_CACHE_DIR=.gpu/gains python3 -c "
from studies.montecarlo.study import load_study
from studies.montecarlo.study_gains import study_gains
study_gains(load_study('studies/bench/gpu_study.toml'))
print('gains cached in .gpu/gains')"
    ;;
  run)
    out="${2:?usage: gpu.sh run OUT}"
    mkdir -p "$out"
    if [ -d .gpu/wheels ]; then
      python3 -m pip install -q --no-index --no-deps --no-compile --target /tmp/eabs-site \
        .gpu/wheels/*.whl
      export PYTHONPATH="/tmp/eabs-site:${PYTHONPATH:-}"
    fi
    export PYTHONPATH="$PWD:${PYTHONPATH:-}" EABS_CACHE_DIR="$PWD/.gpu/gains" PYTHONUNBUFFERED=1
    nvidia-smi --query-gpu=name,memory.total --format=csv | tee "$out/gpu.txt" || true
    python3 -m studies.bench.gpu --out "$out" 2>&1 | tee "$out/gpu_bench.log"
    python3 -m studies.cli montecarlo --config studies/bench/gpu_study.toml --out "$out/study" \
      2>&1 | tee "$out/study.log"
    ;;
  *)
    sed -n 2,13p "$0"; exit 2 ;;
esac
