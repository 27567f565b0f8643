#!/usr/bin/env bash
# The ablations from scratch in one go, timed: the play data and its features, the four variant dynamics
# models (two one-thread training processes), then all 40 cells in two one-thread workers.
#
#     MUJOCO_GL=egl bash scripts/playtable/ablations_from_scratch.sh runs/ablations_scratch \
#         results/playtable/ablations_scratch
#
# ROOT must not exist: it is made from the shipped stack (the encoder, policy, main dynamics model and goals),
# so everything the variants are trained on is made here. ROOT/phases.txt gets the wall time of each phase (UTC
# start and end, seconds) as it ends, and the training logs sit beside it; OUT gets the experiment's results and,
# at the end, a copy of phases.txt.
set -euo pipefail

root=${1:?usage: ablations_from_scratch.sh ROOT OUT}
out=${2:?usage: ablations_from_scratch.sh ROOT OUT}
if [ -e "$root" ]; then
    echo "ROOT $root exists; pass a new directory (this script makes it from the shipped stack)" >&2
    exit 2
fi
if [ -e "$out" ]; then
    echo "OUT $out exists; pass a new directory (this script writes the results there)" >&2
    exit 2
fi
assets=$(python -c "import dynaguide, pathlib; print(pathlib.Path(dynaguide.__file__).parent / 'assets' / 'playtable')")
phases="$root/phases.txt"
start_all=$(date +%s)

record() {  # record NAME STARTED: append NAME's start, end (now) and seconds to phases.txt
    echo "$1 $(date -u -d "@$2" +%FT%TZ) $(date -u +%FT%TZ) $(($(date +%s) - $2)) s" >> "$phases"
}

phase() {  # phase NAME COMMAND...: run it and record its wall time
    local name=$1 started
    shift
    started=$(date +%s)
    "$@"
    record "$name" "$started"
}

train_two() {  # the four variants in two training processes, as docs/results.md measured them
    dynaguide playtable-train --root "$root" --threads 1 --stages dynamics_no_noise dynamics_full \
        > "$root/train_no_noise_full.log" 2>&1 &
    local first=$!
    dynaguide playtable-train --root "$root" --threads 1 --stages dynamics_narrow dynamics_light \
        > "$root/train_narrow_light.log" 2>&1
    wait "$first"
}

cp -r "$assets" "$root"
phase collect_features dynaguide playtable-train --root "$root" --threads 1 --stages collect features
phase train_variants train_two
phase cells dynaguide experiment ablations --root "$root" --out "$out" --workers 2 --compact --threads 1 \
    --rollouts 50 --num-envs 50
record total "$start_all"
cp "$phases" "$out/phases.txt"
