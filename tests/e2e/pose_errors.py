"""Per-image pose errors of a colorize report against the bundle's reference.

usage: pose_errors.py BUNDLE REPORT -> JSON {name: {status, deg, m, T, placed}}
(placed: the joint photometric step accepted a new pose for the image).
"""
import json
import math
import sys


def rotation(q):
    x, y, z, w = q
    return [[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]]


def main(bundle, report):
    ref = {}
    for line in open(f"{bundle}/ground_truth/reference_poses.txt"):
        if line.strip() and not line.startswith("#"):
            f = line.split()
            ref[f[0]] = [float(v) for v in f[1:]]
    out = {}
    for im in json.load(open(report))["images"]:
        T, g = im["T_world_camera"], ref[im["name"]]
        A = [[T[4 * r + c] for c in range(3)] for r in range(3)]
        R = rotation(g[3:])
        tr = sum(R[k][i] * A[k][i] for i in range(3) for k in range(3))
        deg = math.degrees(math.acos(max(-1.0, min(1.0, (tr - 1) / 2))))
        out[im["name"]] = {"status": im["status"], "deg": deg,
                           "m": math.dist([T[3], T[7], T[11]], g[:3]), "T": T,
                           "placed": im.get("joint", {}).get("accepted", False)}
    print(json.dumps(out))


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
