#!/usr/bin/env bash
# Everything issue 7 asks of a GPU, as one prepared run for a session that is lent
# one (the device tool gives 15 minutes in all, start included): the CUDA tests, the
# speed table on CUDA beside the authors' code, torch.compile with and without CUDA
# graphs (compile mode reduce-overhead) on the unilateral scene, memory against scene
# size in both memory modes (torch.cuda.max_memory_allocated), then the whole suite
# with what time is left.
#
#   benchmarks/cuda_check.sh --prepare PATH_OF_AUTHORS_CLONE   # here, once: fills .reference/
#   benchmarks/cuda_check.sh                                   # there (carry .reference)
#
# --prepare copies the authors' model/ package and einops (pure Python, which a GPU
# image may lack) into the git-ignored .reference/; nothing of it is committed.
# Results go to $OUT (the device tool's folder) or benchmarks/results/cuda.
# DEVICE=cpu SCENES=plate COMPILE_SCENE=plate runs the same steps here, as a dry run
# (PYTHON=.venv/bin/python names the interpreter where it is not python).
set -uo pipefail
cd "$(dirname "$0")/.."
python=${PYTHON:-python}  # the interpreter with torch_unisoma's requirements

if [ "${1:-}" = "--prepare" ]; then
    set -e
    clone=${2:?give the path of a clone of github.com/therontau0054/Unisoma}
    einops=$("$python" -c 'import einops, os; print(os.path.dirname(einops.__file__))')
    rm -rf .reference && mkdir -p .reference/site
    cp -r "$clone/model" .reference/model
    cp -r "$einops" .reference/site/einops
    echo "prepared .reference ($(du -sh .reference | cut -f1))"
    exit 0
fi

device=${DEVICE:-cuda}
scenes=${SCENES:-plate grasp bilateral extruding unilateral}
out=${OUT:-benchmarks/results/cuda}
mkdir -p "$out"
export PYTHONPATH="$PWD/.reference/site${PYTHONPATH:+:$PYTHONPATH}"
if [ "$device" = cuda ]; then
    "$python" -c "import torch, sys; sys.exit(0 if torch.cuda.is_available() else 'no CUDA device')" || exit 2
    nvidia-smi > "$out/nvidia-smi.txt" 2>&1
fi
reference=()
[ -d .reference/model ] && reference=(--reference "$PWD/.reference")

step() {  # name, time limit in s, command...: a stage that fails or runs out is reported, the rest still run
    local name=$1 limit=$2; shift 2
    local start=$SECONDS
    timeout "$limit" "$@" > "$out/$name.txt" 2>&1
    echo "$name: exit $? after $((SECONDS - start)) s ($out/$name.txt)"
    tail -n 3 "$out/$name.txt"
}

# The device tool allows 600 s per command: the stage limits sum to 580, the most
# wanted first. Each speed stage prints its table only at its end.
step tests-cuda 80 "$python" -m pytest -q -p no:cacheprovider -k cuda
# shellcheck disable=SC2086
step speed 200 "$python" benchmarks/speed.py --device "$device" --rounds 1 --reps 10 --scenes $scenes \
    "${reference[@]}" --json "$out/speed-$device.json"
for mode in default reduce-overhead; do
    step "compile-$mode" 110 "$python" benchmarks/speed.py --device "$device" --rounds 1 --reps 10 \
        --scenes "${COMPILE_SCENE:-unilateral}" --precisions fp32 --compile-modes "$mode" \
        --json "$out/compile-$mode-$device.json"
done
step scale 60 "$python" benchmarks/scale.py --device "$device" --train 50000 200000 --predict 1000000 \
    --json "$out/scale-$device.json"
step tests 20 "$python" -m pytest -q -p no:cacheprovider -x
