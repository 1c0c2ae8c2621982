"""Every test runs on one torch thread: on a loaded 2-core machine a tiny training took 4 s
with one thread and 17 s with two (the tests are small, so threads only add contention)."""

import torch

torch.set_num_threads(1)
