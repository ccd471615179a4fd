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


def pytest_collection_modifyitems(session, config, items):
    """The notebooks first, longest first (by the last full run's times, ``figures/reproduce.json``),
    then the unit tests: with ``--dist worksteal`` (in the addopts) the two workers start on the
    two longest notebooks and the short tests fill in around them, instead of two long notebooks
    landing last on one worker."""
    import json
    from pathlib import Path

    times_file = Path(__file__).resolve().parents[1] / "figures" / "reproduce.json"
    try:
        times = {k: v["seconds"] for k, v in json.loads(times_file.read_text())["notebooks"].items()}
    except (OSError, ValueError, KeyError, TypeError):
        times = {}

    def cost(item) -> float:
        name = Path(str(item.fspath)).name
        return times.get(name, 1.0) if name.endswith(".ipynb") else 0.0

    items.sort(key=cost, reverse=True)  # stable: the unit tests keep their order
