import os

# Tests and the notebooks they execute run at reduced sizes unless told otherwise.
os.environ.setdefault("TDCR_FAST", "1")

# Under pytest-xdist (``-n``, in the addopts) the workers run side by side, one per core: each
# then keeps to one thread (torch, numba, BLAS), and so do the notebook kernels it starts (they
# inherit the environment). Threads beyond the cores oversubscribe them, and torch's spinning
# threads then make a closed-loop notebook many times slower. Set before torch is imported.
if os.environ.get("PYTEST_XDIST_WORKER"):
    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
        os.environ.setdefault(var, "1")
