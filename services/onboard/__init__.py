"""The onboard navigator: costmap layers, RRT + A* planning, controllers and a safety supervisor."""

import os

# The policy's matrix products are small: on the robot's few cores one BLAS thread is the fastest,
# and BLAS threads competing with the costmap and the other processes made a control cycle 3-4x
# slower (tests/bench/bench_onboard.py). Only effective before numpy is first imported.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
