#!/bin/bash
# Model selection: the policy's success in campus and lab on a validation seed (1; REPORT.md's
# tables use seed 0), 200 episodes each, for every checkpoint given. PPO's quality swings from one
# checkpoint to the next, so the committed policy is the best of the late ones on this seed.
#   bash models/policy/validate.sh runs/policy/keep/ckpt_*.pt
# Results: runs/policy/val/<checkpoint>.json (skipped when present), one summary line per checkpoint.
set -e
cd "$(dirname "$0")/../.."
mkdir -p runs/policy/val
for ck in "$@"; do
    out=runs/policy/val/$(basename "$ck" .pt).json
    [ -f "$out" ] || .venv/bin/python -m services.policy_eval --policy "$ck" --controllers policy --seed 1 \
        --scenarios campus,lab --episodes 200 --json "$out" > /dev/null
    .venv/bin/python - "$out" <<'EOF'
import json, sys
d = json.load(open(sys.argv[1]))
r = d["results"]
print(f"{d['meta']['step']:>11,}  campus {r['campus']['policy']['success']:.3f} / {r['campus']['policy']['collision']:.3f}"
      f"  lab {r['lab']['policy']['success']:.3f} / {r['lab']['policy']['collision']:.3f}"
      f"  mean success {(r['campus']['policy']['success'] + r['lab']['policy']['success']) / 2:.3f}")
EOF
done
