#!/usr/bin/env python3
"""Independent COCO-style 3D detection AP for yaw-only boxes (numpy + shapely).

Reads a case JSON (argv[1]):
  {"max_detections": n,
   "groups": [{"detections": [{"center": [x, y, z], "size": [sx, sy, sz], "yaw": r,
                               "class_id": c, "score": s}, ...],
               "ground_truth": [{"center": ..., "size": ..., "yaw": ..., "class_id": c}, ...]}]}
and prints {"map", "map_25", "map_50", "precision_20", "recall_20",
            "per_class": {"<id>": {"ap", "ap_per_iou", "num_gt", "num_pred"}}}.

IoU of two boxes rotated about z only: footprint polygon intersection area (shapely) times the
overlap of their z extents. AP: pycocotools' accumulation (101 recall points, precision
envelope, searchsorted left), IoU thresholds np.linspace(0.05, 0.5, 10), maxDets per group and
class, greedy matching in descending score to the unmatched GT of highest IoU >= threshold
(first GT on ties), all classes pooled for precision/recall at IoU 0.2.
"""

import json
import math
import sys

import numpy as np
from shapely.geometry import Polygon

IOU_THRESHOLDS = np.linspace(0.05, 0.5, 10)
RECALL_THRESHOLDS = np.linspace(0.0, 1.0, 101)
PR_IOU = 0.2


def footprint(box):
    cx, cy, _ = box["center"]
    hx, hy = box["size"][0] / 2.0, box["size"][1] / 2.0
    c, s = math.cos(box["yaw"]), math.sin(box["yaw"])
    corners = [(-hx, -hy), (hx, -hy), (hx, hy), (-hx, hy)]
    return Polygon([(cx + c * x - s * y, cy + s * x + c * y) for x, y in corners])


def volume(box):
    return float(np.prod(box["size"]))


def iou(a, b):
    za = (a["center"][2] - a["size"][2] / 2.0, a["center"][2] + a["size"][2] / 2.0)
    zb = (b["center"][2] - b["size"][2] / 2.0, b["center"][2] + b["size"][2] / 2.0)
    dz = min(za[1], zb[1]) - max(za[0], zb[0])
    if dz <= 0.0:
        return 0.0
    inter = footprint(a).intersection(footprint(b)).area * dz
    union = volume(a) + volume(b) - inter
    return inter / union if inter > 0.0 and union > 0.0 else 0.0


def match(ious, num_gt, thr):
    """Greedy matching; rows of ious are detections in descending score."""
    thr = min(thr, 1.0 - 1e-10)
    taken = np.zeros(num_gt, dtype=bool)
    tp = np.zeros(ious.shape[0], dtype=bool)
    for d in range(ious.shape[0]):
        free = np.flatnonzero(~taken & (ious[d] >= thr))
        if free.size:
            g = free[np.argmax(ious[d, free])]
            taken[g] = True
            tp[d] = True
    return tp


def average_precision(tp, num_gt):
    nd = len(tp)
    tps = np.cumsum(tp).astype(float)
    fps = np.cumsum(~tp).astype(float)
    rc = tps / num_gt
    pr = tps / (tps + fps + np.spacing(1))
    for i in range(nd - 1, 0, -1):
        if pr[i] > pr[i - 1]:
            pr[i - 1] = pr[i]
    q = np.zeros(len(RECALL_THRESHOLDS))
    inds = np.searchsorted(rc, RECALL_THRESHOLDS, side="left")
    for k, i in enumerate(inds):
        if i < nd:
            q[k] = pr[i]
    return float(np.mean(q))


def evaluate(case):
    max_det = case["max_detections"]
    thresholds = list(IOU_THRESHOLDS) + [PR_IOU]
    pooled = {}  # class -> list of (score, [tp per threshold]) in group order
    num_gt = {}
    for group in case["groups"]:
        dets, gts = group["detections"], group["ground_truth"]
        classes = sorted({d["class_id"] for d in dets} | {g["class_id"] for g in gts})
        for c in classes:
            cd = [d for d in dets if d["class_id"] == c]
            order = np.argsort([-d["score"] for d in cd], kind="stable")[:max_det]
            cd = [cd[i] for i in order]
            cg = [g for g in gts if g["class_id"] == c]
            num_gt[c] = num_gt.get(c, 0) + len(cg)
            ious = np.array([[iou(d, g) for g in cg] for d in cd]).reshape(len(cd), len(cg))
            tps = [match(ious, len(cg), t) for t in thresholds]
            entries = pooled.setdefault(c, [])
            for k, d in enumerate(cd):
                entries.append((d["score"], [bool(t[k]) for t in tps]))
    per_class = {}
    total_tp = total_det = total_gt = 0
    for c in sorted(num_gt):
        entries = pooled.get(c, [])
        order = np.argsort([-s for s, _ in entries], kind="mergesort")
        entries = [entries[i] for i in order]
        tp_pr = sum(e[1][-1] for e in entries)
        total_tp += tp_pr
        total_det += len(entries)
        total_gt += num_gt[c]
        aps = []
        if num_gt[c] > 0:
            for k in range(len(IOU_THRESHOLDS)):
                tp = np.array([e[1][k] for e in entries], dtype=bool)
                aps.append(average_precision(tp, num_gt[c]) if len(tp) else 0.0)
        per_class[str(c)] = {
            "ap": float(np.mean(aps)) if aps else None,
            "ap_per_iou": aps,
            "num_gt": num_gt[c],
            "num_pred": len(entries),
        }
    with_gt = [v for v in per_class.values() if v["num_gt"] > 0]

    def mean_at(k):
        return float(np.mean([v["ap_per_iou"][k] for v in with_gt])) if with_gt else None

    return {
        "map": float(np.mean([v["ap"] for v in with_gt])) if with_gt else None,
        "map_25": mean_at(4),
        "map_50": mean_at(9),
        "precision_20": total_tp / total_det if total_det else None,
        "recall_20": total_tp / total_gt if total_gt else None,
        "per_class": per_class,
    }


def main():
    with open(sys.argv[1]) as f:
        case = json.load(f)
    json.dump(evaluate(case), sys.stdout)


if __name__ == "__main__":
    main()
