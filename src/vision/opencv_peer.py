"""OpenCV beside `detangle bench vision`: the same Sobel sums of the same frames.

Run by the bench with this file's text as `python -c`, never imported. It
needs `cv2` (opencv-python-headless) and numpy in the Python that runs it.

It first prints one JSON line, {"opencv": version, "threads": n}, or
{"error": why} when cv2 does not import, and exits. Then for each JSON line
{"path", "width", "height", "runs"} on stdin (a raw 8-bit grey frame in the
file at "path") it prints one JSON line {"sum_x", "sum_y", "times_ms"}: the
sums of |Gx| and |Gy| and each run's time in milliseconds.

The sums are OpenCV's fastest path: Sobel with ksize 3 into CV_16S in x and
in y (BORDER_REPLICATE, as detangle), then cv2.norm(NORM_L1) of each, all in
OpenCV and on its own threads (both cores by default). The two gradient
images are allocated once per frame size and reused, as a C++ caller keeps
its Mats: allocated anew at each call, 8 MB at 1080p, the page faults alone
make it ten times slower on a VM.
"""

import json
import sys
import time

try:
    import cv2
    import numpy as np
except Exception as e:  # noqa: BLE001 - any reason is the answer
    print(json.dumps({"error": f"{type(e).__name__}: {e}"}), flush=True)
    sys.exit(1)


def sums(grey, gx, gy):
    cv2.Sobel(grey, cv2.CV_16S, 1, 0, dst=gx, ksize=3, borderType=cv2.BORDER_REPLICATE)
    cv2.Sobel(grey, cv2.CV_16S, 0, 1, dst=gy, ksize=3, borderType=cv2.BORDER_REPLICATE)
    return cv2.norm(gx, cv2.NORM_L1), cv2.norm(gy, cv2.NORM_L1)


print(json.dumps({"opencv": cv2.__version__, "threads": cv2.getNumThreads()}), flush=True)
for line in sys.stdin:
    ask = json.loads(line)
    grey = np.fromfile(ask["path"], dtype=np.uint8).reshape(ask["height"], ask["width"])
    gx, gy = np.empty(grey.shape, np.int16), np.empty(grey.shape, np.int16)
    sum_x, sum_y = sums(grey, gx, gy)
    times = []
    for _ in range(ask["runs"]):
        start = time.perf_counter()
        sums(grey, gx, gy)
        times.append((time.perf_counter() - start) * 1e3)
    print(json.dumps({"sum_x": sum_x, "sum_y": sum_y, "times_ms": times}), flush=True)
