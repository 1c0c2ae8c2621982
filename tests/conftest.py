"""The suite's thread policy, in one place. Every test runs on one torch thread: on a loaded
2-core machine a tiny training took 4 s with one thread and 17 s with two (the tests are
small, so threads only add contention). OpenMP's spin-waiting is bounded before torch loads
its runtime, as ``import mad3pg`` does for every other entry point (``mad3pg.threads``);
the tests that measure threads start their own processes."""

import os

os.environ.setdefault("GOMP_SPINCOUNT", "10000")

import torch  # noqa: E402

torch.set_num_threads(1)
