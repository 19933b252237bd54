"""dectrig-net: a networked testbed for decentralized event-triggered control."""

import os as _os

# The matrices here are tiny (n <= 10): OpenBLAS worker threads only spin and
# steal the cores that the testbed's other processes need. Must precede numpy.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    _os.environ.setdefault(_var, "1")
