"""Simulator of the electromechanical positioning system (EMPS), importable without ROS."""

import os

# Every matrix of the control loop is tiny (at most 15 x 8): BLAS threads only add latency,
# and on a loaded 2-core machine they stall a 1 kHz loop for milliseconds. Default to one
# thread; it takes effect when this package is imported before numpy, as its executables do.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
