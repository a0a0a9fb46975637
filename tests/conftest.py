"""Suite-wide settings: one BLAS thread per process (the suite starts worker processes of its own,
and oversubscribed BLAS threads on a small machine cost far more than they give)."""

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")
