"""Recognise human-to-robot handover gestures from single RGB images."""

import os

__version__ = "0.1.0"

# torch's OpenMP threads otherwise spin while they wait for each other: beside any other busy process (a robot's
# other software, a second job) a thread that lost its core stalls every convolution, and 2 threads on 2 shared
# cores ran realtime's models 3.5x slower than 1 thread (0.86 against 0.25 s a frame passive; docs/benchmarks.md).
# Read once, when torch loads; a value already set wins.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
