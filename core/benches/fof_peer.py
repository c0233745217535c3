"""The peer for the FoF benchmark: scipy's periodic k-d tree pairs plus graph components.

Usage (in a throwaway virtualenv with numpy and scipy, outside the repository):
    python fof_peer.py SNAPSHOT [--b 0.2]
SNAPSHOT is a little-endian single-file Gadget format-1 snapshot with float32 positions (what
`ttt synth` writes). Prints one JSON object with the timings, the group count (>= 20 members) and
the peak resident memory of this process, to compare with `ttt bench SNAPSHOT`.
"""
import argparse
import json
import resource
import struct
import time

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree


def read_positions(path):
    with open(path, "rb") as f:
        (marker,) = struct.unpack("<i", f.read(4))
        if marker != 256:
            raise SystemExit(f"{path}: not a little-endian format-1 Gadget file")
        header = f.read(256)
        f.read(4)
        npart = struct.unpack("<6I", header[:24])
        box = struct.unpack("<d", header[128:136])[0]
        n = sum(npart)
        (size,) = struct.unpack("<i", f.read(4))
        if size != 12 * n:
            raise SystemExit(f"{path}: expected float32 positions")
        pos = np.fromfile(f, dtype="<f4", count=3 * n).reshape(n, 3).astype(np.float64)
    return np.mod(pos, box), box, n


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("snapshot")
    parser.add_argument("--b", type=float, default=0.2)
    args = parser.parse_args()
    t0 = time.perf_counter()
    pos, box, n = read_positions(args.snapshot)
    pos[pos >= box] = 0.0
    t_read = time.perf_counter() - t0
    linking = args.b * box / round(n ** (1 / 3))
    t1 = time.perf_counter()
    tree = cKDTree(pos, boxsize=box)
    pairs = tree.query_pairs(linking, output_type="ndarray")
    graph = coo_matrix((np.ones(len(pairs), dtype=np.int8), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    _, labels = connected_components(graph, directed=False)
    t_fof = time.perf_counter() - t1
    sizes = np.bincount(labels)
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(json.dumps({
        "peer": "scipy cKDTree.query_pairs + csgraph.connected_components",
        "n_particles": int(n),
        "read_seconds": t_read,
        "fof_seconds": t_fof,
        "pairs": int(len(pairs)),
        "fof_groups_min_20": int((sizes >= 20).sum()),
        "peak_rss_mb": peak_mb,
    }))


if __name__ == "__main__":
    main()
