import os

# Tests and the notebooks they execute run at reduced sizes unless told otherwise.
os.environ.setdefault("TDCR_FAST", "1")
