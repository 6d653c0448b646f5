#!/usr/bin/env python3
"""Independent reading of ATEK WebDataset shards with plain Python (tarfile, torch.load,
json, PIL) -- no ATEK, no webdataset -- written to expected.json for the Rust importer's
tests.

  python3 read_expected.py [--shards DIR/shards-*.tar ...] [--out expected.json]

Defaults: every testdata/atek/<seq>/shards-*.tar next to this file, expected.json here.
Floats are the stored values converted to Python floats (float32 values are exact in
JSON's double); compare float32 members after casting to f32.
"""

import argparse
import glob
import hashlib
import io
import json
import os
import re
import tarfile

import numpy as np
import torch
from PIL import Image

HERE = os.path.dirname(os.path.abspath(__file__))
CAMERAS = ["camera-rgb", "camera-slam-left", "camera-slam-right"]


def load_samples(paths):
    """{sample key: {member suffix: bytes}}, in tar order, plus shard of each key."""
    samples, shard_of = {}, {}
    for path in paths:
        with tarfile.open(path) as tar:
            for m in tar.getmembers():
                if not m.isfile():
                    continue
                key, suffix = m.name.split(".", 1)
                samples.setdefault(key, {})[suffix] = tar.extractfile(m).read()
                shard_of[key] = os.path.relpath(path, HERE)
    return samples, shard_of


def tload(b):
    return torch.load(io.BytesIO(b), weights_only=True)


def tl(x):
    return x.tolist()


def jpeg_info(b):
    with Image.open(io.BytesIO(b)) as im:
        mode, size = im.mode, im.size
        a = np.asarray(im).astype(np.float64)
    info = {"sha256": hashlib.sha256(b).hexdigest(), "bytes": len(b), "pil_mode": mode,
            "width": size[0], "height": size[1], "mean": float(a.mean())}
    if a.ndim == 3:
        info["mean_per_channel"] = [float(v) for v in a.reshape(-1, a.shape[2]).mean(0)]
    return info


def member_kind(suffix, data):
    if suffix.endswith(".pth"):
        x = tload(data)
        return {"kind": "tensor", "dtype": str(x.dtype).replace("torch.", ""),
                "shape": list(x.shape)}
    if suffix.endswith(".json"):
        return {"kind": "json"}
    if suffix.endswith(".txt"):
        return {"kind": "txt", "value": data.decode("utf-8")}
    if suffix.endswith(".jpeg"):
        with Image.open(io.BytesIO(data)) as im:
            return {"kind": "jpeg", "pil_mode": im.mode, "width": im.size[0],
                    "height": im.size[1]}
    return {"kind": "bytes"}


def pattern(suffix):
    s = re.sub(r"_\d+\.jpeg$", "_{i}.jpeg", suffix)
    return re.sub(r"^gt_data#efm_gt\+\d+\+", "gt_data#efm_gt+{timestamp_ns}+", s)


def summarize(m):
    out = {"sequence_name": m["sequence_name.txt"].decode("utf-8")}
    cams = {}
    for cam in CAMERAS:
        p = f"mfcd#{cam}+"
        if p + "capture_timestamps_ns.pth" not in m:
            continue
        n = len(tload(m[p + "capture_timestamps_ns.pth"]))
        frames = sorted(int(k[len(p) + len("images_"):-len(".jpeg")])
                        for k in m if k.startswith(p + "images_"))
        first = jpeg_info(m[f"{p}images_{frames[0]}.jpeg"])
        last = jpeg_info(m[f"{p}images_{frames[-1]}.jpeg"])
        cams[cam] = {
            "camera_label": m[p + "camera_label.txt"].decode(),
            "origin_camera_label": m[p + "origin_camera_label.txt"].decode(),
            "camera_model_name": m[p + "camera_model_name.txt"].decode(),
            "num_frames": n,
            "num_jpeg_members": len(frames),
            "capture_timestamps_ns": tl(tload(m[p + "capture_timestamps_ns.pth"])),
            "frame_ids": tl(tload(m[p + "frame_ids.pth"])),
            "exposure_durations_s": tl(tload(m[p + "exposure_durations_s.pth"])),
            "gains": tl(tload(m[p + "gains.pth"])),
            "projection_params": tl(tload(m[p + "projection_params.pth"])),
            "camera_valid_radius": tl(tload(m[p + "camera_valid_radius.pth"])),
            "T_device_camera": tl(tload(m[p + "t_device_camera.pth"])),
            "width": first["width"],
            "height": first["height"],
            "first_frame_jpeg": first,
            "last_frame_jpeg": last,
        }
    out["cameras"] = cams
    out["trajectory"] = {
        "mtd#ts_world_device": tl(tload(m["mtd#ts_world_device.pth"])),
        "mtd#capture_timestamps_ns": tl(tload(m["mtd#capture_timestamps_ns.pth"])),
        "mtd#gravity_in_world": tl(tload(m["mtd#gravity_in_world.pth"])),
    }
    pts = tload(m["msdpd#points_world+stacked.pth"])
    ds = tload(m["msdpd#points_dist_std+stacked.pth"])
    ids = tload(m["msdpd#points_inv_dist_std+stacked.pth"])
    lengths = tl(tload(m["msdpd#points_world_lengths.pth"]))
    frames, off = [], 0
    for n in lengths:
        frames.append({"num_points": n, "first_point_world": tl(pts[off]),
                       "first_dist_std": float(ds[off]),
                       "first_inv_dist_std": float(ids[off]),
                       "num_unique_points": int(torch.unique(pts[off:off + n], dim=0)
                                                .shape[0])})
        off += n
    out["semidense"] = {
        "msdpd#capture_timestamps_ns": tl(tload(m["msdpd#capture_timestamps_ns.pth"])),
        "msdpd#points_world_lengths": lengths,
        "total_points": int(pts.shape[0]),
        "msdpd#points_volumn_min": tl(tload(m["msdpd#points_volumn_min.pth"])),
        "msdpd#points_volumn_max": tl(tload(m["msdpd#points_volumn_max.pth"])),
        "frames": frames,
    }
    gt_json = json.loads(m["gt_data.json"])
    gt = {}
    for ts, per_cam in gt_json["efm_gt"].items():
        gt[ts] = {}
        for cam, d in per_cam.items():
            p = f"gt_data#efm_gt+{ts}+{cam}+"
            gt[ts][cam] = {
                "instance_ids": tl(tload(m[p + "instance_ids.pth"])),
                "category_ids": tl(tload(m[p + "category_ids.pth"])),
                "category_names": d["category_names"],
                "object_dimensions": tl(tload(m[p + "object_dimensions.pth"])),
                "ts_world_object": tl(tload(m[p + "ts_world_object.pth"])),
            }
    out["gt_data"] = {"efm_gt": gt}
    out["gt_data.json"] = gt_json
    return out


def dumps(x, indent=0):
    """JSON with one key per line, but lists of scalars / of lists of scalars inline."""
    pad, pad1 = " " * indent, " " * (indent + 1)

    def flat(v):
        return not isinstance(v, (dict, list)) or (
            isinstance(v, list) and all(flat(e) and not isinstance(e, dict) for e in v))

    if isinstance(x, dict):
        if not x:
            return "{}"
        items = [f"{pad1}{json.dumps(k)}: {dumps(v, indent + 1)}" for k, v in x.items()]
        return "{\n" + ",\n".join(items) + "\n" + pad + "}"
    if isinstance(x, list) and not flat(x):
        return "[\n" + ",\n".join(pad1 + dumps(v, indent + 1) for v in x) + "\n" + pad + "]"
    return json.dumps(x, separators=(", ", ": "))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--shards", nargs="*")
    ap.add_argument("--out", default=os.path.join(HERE, "expected.json"))
    args = ap.parse_args()
    paths = args.shards or sorted(glob.glob(os.path.join(HERE, "*", "shards-*.tar")))
    samples, shard_of = load_samples(paths)
    keys = sorted(samples)
    first = samples[keys[0]]
    result = {
        "shards": [os.path.relpath(p, HERE) for p in paths],
        "sample_keys": keys,
        "sample_shard": {k: shard_of[k] for k in keys},
        "num_members_per_sample": {k: len(samples[k]) for k in keys},
        "first_sample_member_names": sorted(first),
        "member_types": {},
        "samples": {k: summarize(samples[k]) for k in keys},
    }
    for suffix in sorted(first):
        pat = pattern(suffix)
        info = member_kind(suffix, first[suffix])
        if info.get("kind") == "tensor" and pat.startswith("gt_data#"):
            info["shape"] = ["N"] + info["shape"][1:]  # N = instances visible in that camera
        result["member_types"].setdefault(pat, info)
    with open(args.out, "w") as f:
        f.write(dumps(result) + "\n")
    print(f"wrote {args.out}: {len(keys)} samples from {len(paths)} shard(s)")


if __name__ == "__main__":
    main()
