#!/bin/bash
# The evaluation behind models/policy/REPORT.md: the policy, the policy behind the safety shield and
# the three baselines, seed 0, three processes side by side on 2 cores (about 25 minutes). Campus and lab get 400 episodes: their
# collision rates sit near the 2% target, where 200 episodes (4 vs 6 collisions) cannot tell.
# Results go to runs/policy/eval_{crossing,blind,campus,lab}.{json,md,log}
#   bash models/policy/evaluate.sh [POLICY.npz]
set -e
cd "$(dirname "$0")/../.."
P=${1:-runs/policy/final_policy.npz}
mkdir -p runs/policy
[ -f "$P" ] || cp models/policy/policy.npz "$P"   # evaluate a copy: a training run rewrites policy.npz
run() {  # name, then eval-policy arguments
    local out=runs/policy/eval_$1; shift
    .venv/bin/python -m services.policy_eval --policy "$P" "$@" --json "$out.json" --markdown "$out.md" > "$out.log" 2>&1
}
( run crossing --scenarios circle_crossing5,circle_crossing10,robots_circle --episodes 300
  run blind --scenarios circle_crossing5,circle_crossing10 --invisible --episodes 300 ) &
run campus --scenarios campus --episodes 400 &
run lab --scenarios lab --episodes 400 &
wait
cat runs/policy/eval_{crossing,blind,campus,lab}.md
