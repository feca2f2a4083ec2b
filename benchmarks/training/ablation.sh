#!/usr/bin/env bash
# Trains one of the paper's ablation variants (wp, fi, es) or DHC with the shipped checkpoints'
# recipe and budget, stage after stage, and picks up where it stopped when run again:
#   1. stage 1's recipe (sigma-small-dqfd.yaml as of commit d7f63ed) to 6000 updates
#      (the shipped runs were stopped by hand at 5916 / 6231),
#   2. sigma-small-dqfd.yaml to 9000, 3. sigma-small-dagger.yaml to 17000,
#   4. sigma-small-crowd.yaml to 22000 (the shipped policies' update count).
# Each stage resumes the run folder's checkpoint with --variant in place of the recipe's.
# Each stage's final policy is kept as OUT/stages/policy-<updates>.pt. Ctrl-C (or SIGTERM)
# stops the current stage with a checkpoint and ends the chain.
#
#   bash benchmarks/training/ablation.sh wp [runs/wp]
set -euo pipefail
variant=${1:?usage: ablation.sh VARIANT [OUT]}
out=${2:-runs/$variant}
cd "$(git rev-parse --show-toplevel)"

stage1=$(mktemp --suffix=.yaml)
trap 'rm -f "$stage1"' EXIT
git show d7f63ed:sigma/train/recipes/sigma-small-dqfd.yaml > "$stage1"

updates() {  # the run's update count (0 before its first checkpoint)
    [ -f "$out/checkpoint.pt" ] || { echo 0; return; }
    python - "$out/checkpoint.pt" <<'EOF'
import sys, torch
state = torch.load(sys.argv[1], map_location="cpu", weights_only=True)
print(int(state["learner"]["updates"]))
EOF
}

stage() {  # stage CONFIG TARGET NAME
    local done_
    done_=$(updates)
    if [ "$done_" -ge "$2" ]; then
        echo "$out: $done_ updates, past $3's $2; skipped"
        return
    fi
    local resume=()
    [ -f "$out/checkpoint.pt" ] && resume=(--resume)
    python -m sigma.train --config "$1" --variant "$variant" --updates "$2" --backend inline \
        --out "$out" "${resume[@]}"
    # each stage's final policy, for the evaluation (the next stage rewrites policy.pt)
    mkdir -p "$out/stages"
    cp "$out/policy.pt" "$out/stages/policy-$2.pt"
}

stage "$stage1" 6000 "stage 1 (d7f63ed's sigma-small-dqfd.yaml)"
stage sigma/train/recipes/sigma-small-dqfd.yaml 9000 "stage 2"
stage sigma/train/recipes/sigma-small-dagger.yaml 17000 "stage 3"
stage sigma/train/recipes/sigma-small-crowd.yaml 22000 "stage 4"
