# snhi tasks. Set up once with `python3 -m venv .venv && .venv/bin/pip install -e '.[dev]'`;
# the recipes find the venv's tools whether or not it is activated. The snhi recipes echo no command
# line (@) and add no error line of just's own ([no-exit-message]): snhi says what went wrong.

export PATH := justfile_directory() / ".venv/bin:" + env_var("PATH")

# arguments reach the commands as "$@", "$1", ... quoted as given, never re-read by the shell
set positional-arguments

# list the recipes
default:
    @just --list

# start every node of deploy/dataflow.yaml on this machine (Ctrl-C or `just down` stops them)
[no-exit-message]
up *ARGS:
    @snhi up "$@"

# stop what `just up` started
[no-exit-message]
down:
    @snhi down

# the whole test suite
test *ARGS:
    python -m pytest -q "$@"

# run the benchmarks and rewrite tests/bench/RESULTS.md
bench *ARGS:
    python -m tests.bench.run "$@"

# train the phrase classifier and its baselines; writes models/nlp/{phrase_classifier.pt,REPORT.md,loss_curves.png}
train-nlp *ARGS:
    python -m models.nlp.train "$@"

# train the PPO collision-avoidance policy (resumable: add --resume); writes models/policy/
train-policy *ARGS:
    nice -n 10 python -m models.policy.train_ppo "$@"

# train the people forecast the laser shield can use; writes models/forecast/{forecast.npz,metrics.json}
train-forecast *ARGS:
    nice -n 10 python -m models.forecast.train "$@"

# evaluate the policy against the ORCA and go-straight baselines (CrowdNav-style metrics)
eval-policy *ARGS:
    snhi eval-policy "$@"

# the whole navigator in the simulator, with and without constraints (docs/system_eval.md)
eval-nav *ARGS:
    python -m services.onboard.compare "$@"

# train the light Mask R-CNN on rendered scenes (resumable: add --resume); writes models/perception/
train-perception *ARGS:
    nice -n 10 python -m models.perception.train "$@"

# parse an instruction against a world's (or a JSON file's) places, e.g. just parse lab "go to the canteen"
[no-exit-message]
parse MAP TEXT:
    @snhi parse --map "$1" "$2"

# exit code 3 when the instruction is not acted on; the reply says why, so just adds no error line
# send an instruction and follow its replies, e.g. just say "go to the cafe" [--timeout 300]
[no-exit-message]
say TEXT *ARGS:
    @snhi say "$@"

# who is alive, their counters and the robot's state
[no-exit-message]
status:
    @snhi status

# publish a recorded MCAP log back onto zenoh, e.g. just replay logs/latest/all*.mcap --rate 2
[no-exit-message]
replay FILE *ARGS:
    @snhi replay "$@"

# what an MCAP log holds (a split one: give its parts, all*.mcap)
[no-exit-message]
info +FILES:
    @snhi info "$@"

# a log recorded with the simulator, task by task against its truth: outcome, zones, collisions, perception
[no-exit-message]
score FILE *ARGS:
    @snhi score "$@"

# the live stack (just up) said a round of instructions, then its log scored (docs/live_eval.md)
[no-exit-message]
tour *ARGS:
    @snhi tour "$@"
