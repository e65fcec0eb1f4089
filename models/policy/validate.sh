#!/bin/bash
# Model selection on a validation seed (SEED, default 1; REPORT.md's tables use seeds 0, 2, 3): the policy alone in every
# scenario whose score can still move - campus (300 episodes), lab (200), robots on a circle (100) and
# both blind crowds (100 each; with people that see the robot the policy is at 99.7% already). The
# robots circle runs in rounds since the seventh session (eval.SCENARIOS); older rows ran it staggered.
# PPO's quality swings from one checkpoint to the next, so the committed policy is the best late one
# by the mean success over these five.
# A checkpoint picked as the best of many on one seed is flattered there (its lucky episodes chose it), so
# compare it with new candidates on a seed that took no part in picking it (SEED=5 since the ninth session).
# CONTROLLER=shield scores the policy behind the laser safety shield, as the robot runs it (tenth session).
#   bash models/policy/validate.sh runs/policy/keep/ckpt_*.pt
#   SEED=5 bash models/policy/validate.sh models/policy/checkpoint.pt runs/policy/ft6/ckpt_*.pt
#   SEED=6 CONTROLLER=shield bash models/policy/validate.sh runs/policy/p1575.pt runs/policy/ft9/ckpt_*.pt
# Results: runs/policy/val_all/<checkpoint>{,.lab,.circle,.blind}.json (skipped when present; with SEED other than
# 1, <run>-<checkpoint>.seed<SEED>...; with CONTROLLER other than policy, ....<CONTROLLER>), a line per checkpoint.
set -e
cd "$(dirname "$0")/../.."
mkdir -p runs/policy/val_all
seed=${SEED:-1}
ctrl=${CONTROLLER:-policy}
ev() {  # output json, then eval-policy arguments
    local out=$1; shift
    [ -f "$out" ] || .venv/bin/python -m services.policy_eval --policy "$ck" --controllers "$ctrl" --seed "$seed" \
        "$@" --json "$out" > /dev/null
}
for ck in "$@"; do
    base=runs/policy/val_all/$(basename "$ck" .pt)
    [ "$seed" = 1 ] || base=runs/policy/val_all/$(basename "$(dirname "$ck")")-$(basename "$ck" .pt).seed$seed
    [ "$ctrl" = policy ] || base=$base.$ctrl
    ev "$base.json" --scenarios campus --episodes 300
    ev "$base.lab.json" --scenarios lab --episodes 200
    ev "$base.circle.json" --scenarios robots_circle --episodes 100
    ev "$base.blind.json" --scenarios circle_crossing5,circle_crossing10 --invisible --episodes 100
    .venv/bin/python - "$base" "$ctrl" <<'PY'
import json, sys
base = sys.argv[1]
d = json.load(open(base + ".json"))
r = {k: v[sys.argv[2]] for f in (".json", ".lab.json", ".circle.json", ".blind.json") for k, v in json.load(open(base + f))["results"].items()}
r = {("blind" + k[len("circle_crossing"):] if k.startswith("circle") else k): v for k, v in r.items()}
cells = "  ".join(f"{k} {v['success']:.3f}/{v['collision']:.3f}" for k, v in r.items())
print(f"{d['meta']['step']:>11,}  {cells}  mean success {sum(v['success'] for v in r.values()) / len(r):.3f}")
PY
done
