"""Oracle for the IDX loader: reads Fashion-MNIST files with Python's gzip and numpy.

stdin: {"dir": folder}. stdout: per set, the shape, the label counts, and the pixel sums
of the first 100 images.
"""
import gzip
import json
import os
import sys

import numpy as np


def read(path):
    opener = gzip.open if os.path.exists(path + ".gz") else open
    real = path + ".gz" if os.path.exists(path + ".gz") else path
    with opener(real, "rb") as f:
        data = f.read()
    ndim = data[3]
    dims = [int.from_bytes(data[4 + 4 * i : 8 + 4 * i], "big") for i in range(ndim)]
    return np.frombuffer(data, dtype=np.uint8, offset=4 + 4 * ndim).reshape(dims)


args = json.load(sys.stdin)
out = {}
for prefix in ("train", "t10k"):
    images = read(os.path.join(args["dir"], f"{prefix}-images-idx3-ubyte"))
    labels = read(os.path.join(args["dir"], f"{prefix}-labels-idx1-ubyte"))
    out[prefix] = {
        "shape": list(images.shape),
        "label_counts": np.bincount(labels, minlength=10).tolist(),
        "first_sums": images[:100].reshape(100, -1).sum(axis=1).astype(int).tolist(),
        "last_label": int(labels[-1]),
    }
json.dump(out, sys.stdout)
