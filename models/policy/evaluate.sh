#!/bin/bash
# The evaluation behind models/policy/REPORT.md: the policy against both baselines, seed 0, two
# processes side by side on 2 cores (about 10 minutes). Results go to runs/policy/eval2_{a,b,c}.*
#   bash models/policy/evaluate.sh [POLICY.npz]
set -e
cd "$(dirname "$0")/../.."
P=${1:-runs/policy/final_policy.npz}
mkdir -p runs/policy
[ -f "$P" ] || cp models/policy/policy.npz "$P"   # evaluate a copy: a training run rewrites policy.npz
E=".venv/bin/python -m services.policy_eval --policy $P"
( $E --scenarios circle_crossing5,circle_crossing10,robots_circle --episodes 300 --json runs/policy/eval2_a.json --markdown runs/policy/eval2_a.md > runs/policy/eval2_a.log 2>&1
  $E --scenarios circle_crossing5,circle_crossing10 --invisible --episodes 300 --json runs/policy/eval2_b.json --markdown runs/policy/eval2_b.md > runs/policy/eval2_b.log 2>&1 ) &
$E --scenarios campus,lab --episodes 200 --json runs/policy/eval2_c.json --markdown runs/policy/eval2_c.md > runs/policy/eval2_c.log 2>&1
wait
cat runs/policy/eval2_a.md runs/policy/eval2_b.md runs/policy/eval2_c.md
