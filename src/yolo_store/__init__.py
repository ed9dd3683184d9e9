"""yolo_store: persistent object map from YOLO detections on organized RGB-D clouds."""
import os

# One BLAS thread per process (before numpy loads OpenBLAS): the nodes share a few cores,
# and OpenBLAS worker threads busy-wait after every call on larger vectors, taking CPU
# time from the other nodes. Set OPENBLAS_NUM_THREADS to override.
os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')
