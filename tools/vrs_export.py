#!/usr/bin/env python3
"""Stream the camera images and factory calibration of an Aria VRS file to stdout.

egovox's importer (`egovox import adt|mps --vrs FILE`) runs this script and reads its output; it
is the only place egovox touches VRS. Reading goes through the official `projectaria-tools`
package, so the decoding of the VRS container, its image codecs and the device calibration is
exactly the one the Aria tools use.

Output (stdout, binary): a sequence of records. Each record is one line of UTF-8 JSON ending in
a newline; a `frame` record is followed by exactly `nbytes` raw bytes of image data.

  {"type": "device", ...}       first: tool version, device calibration, the streams selected
  {"type": "frame", ...}<bytes> one per image, sorted by capture time over all streams
  {"type": "end", "frames": N}  last: how many frame records were written

Frame data is row-major and little-endian: `height * width * channels` elements of `dtype`
(`u8` for camera images, `u16` for depth in millimetres). Everything the C++ side of
projectaria-tools logs is sent to stderr, never mixed into stdout.

Exit codes: 0 success, 2 bad arguments or unreadable input, 3 projectaria-tools (or numpy)
missing.

Usage:
  python3 tools/vrs_export.py VIDEO.vrs [--depth DEPTH.vrs] [--labels camera-rgb,...]
                              [--max-frames N] [--info]
"""

import argparse
import json
import os
import sys

PIP_HINT = "pip install projectaria-tools==2.3.0"

# Stream ids of the Aria Gen1 cameras egovox imports, and their labels.
CAMERA_STREAM_IDS = {
    "214-1": "camera-rgb",
    "1201-1": "camera-slam-left",
    "1201-2": "camera-slam-right",
}
DEFAULT_LABELS = ["camera-rgb", "camera-slam-left", "camera-slam-right"]
# Depth VRS files (ADT depth_images.vrs) use stream ids that the Aria device model does not
# name; their instance number follows the camera order above (1 = rgb, 2 = slam-left,
# 3 = slam-right), as in ADT's segmentations.vrs.
DEPTH_INSTANCE_LABELS = {
    "1": "camera-rgb",
    "2": "camera-slam-left",
    "3": "camera-slam-right",
}


def fail(message, code=2):
    sys.stderr.write(f"vrs_export: {message}\n")
    sys.stderr.flush()
    sys.exit(code)


def parse_args(argv):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("vrs", help="Aria recording (video.vrs)")
    ap.add_argument("--depth", help="depth VRS (ADT depth_images.vrs), optional")
    ap.add_argument(
        "--labels",
        default=",".join(DEFAULT_LABELS),
        help="comma-separated camera labels to export (default: rgb and both SLAM cameras)",
    )
    ap.add_argument(
        "--max-frames", type=int, default=0, help="at most this many frames per stream (0: all)"
    )
    ap.add_argument(
        "--info", action="store_true", help="write only the device record and the end record"
    )
    return ap.parse_args(argv)


def import_tools():
    try:
        import numpy  # noqa: F401
        from projectaria_tools.core import data_provider
    except ImportError as e:
        fail(
            f"cannot import projectaria-tools for {sys.executable} ({e}); install it with: {PIP_HINT}",
            code=3,
        )
    return data_provider


def calibration_record(cam):
    """The JSON form of one projectaria_tools CameraCalibration."""
    t = cam.get_transform_device_camera()
    q = t.rotation().to_quat()  # rows of [w, x, y, z]
    tr = t.translation()
    w, h = (int(v) for v in cam.get_image_size())
    radius = cam.get_valid_radius()  # None: no limit (the eye-tracking cameras)
    return {
        "label": cam.get_label(),
        "model": str(cam.get_model_name()).split(".")[-1],
        "params": [float(v) for v in cam.get_projection_params()],
        "width": w,
        "height": h,
        "valid_radius": float(radius) if radius is not None else 0.0,
        "max_solid_angle": float(cam.get_max_solid_angle()),
        "q_device_camera_wxyz": [float(v) for v in q.reshape(-1)[:4]],
        "t_device_camera": [float(v) for v in tr.reshape(-1)[:3]],
        "serial": cam.get_serial_number(),
        "time_offset_s": float(cam.get_time_offset_sec_device_camera()),
    }


def open_provider(data_provider, path):
    if not os.path.isfile(path):
        fail(f"no such file: {path}")
    provider = data_provider.create_vrs_data_provider(path)
    if provider is None:
        fail(f"projectaria-tools cannot open {path} as a VRS file")
    return provider


def image_streams(provider, labels, source):
    """(stream id string, label, StreamId) of the selected image streams of one provider."""
    from projectaria_tools.core.sensor_data import SensorDataType

    out = []
    for sid in provider.get_all_streams():
        if provider.get_sensor_data_type(sid) != SensorDataType.IMAGE:
            continue
        key = str(sid)
        if source == "video":
            label = provider.get_label_from_stream_id(sid) or CAMERA_STREAM_IDS.get(key)
        else:
            label = DEPTH_INSTANCE_LABELS.get(key.split("-")[-1])
        if label in labels:
            out.append((key, label, sid))
    return out


def main(argv):
    args = parse_args(argv)
    labels = [s for s in args.labels.split(",") if s]
    data_provider = import_tools()

    # Keep the protocol stream for ourselves; anything printed to fd 1 goes to stderr.
    out = os.fdopen(os.dup(1), "wb")
    os.dup2(2, 1)

    video = open_provider(data_provider, args.vrs)
    sources = [("video", video, image_streams(video, labels, "video"))]
    if args.depth:
        depth = open_provider(data_provider, args.depth)
        sources.append(("depth", depth, image_streams(depth, labels, "depth")))

    calib = video.get_device_calibration()
    cameras = []
    if calib is not None:
        for label in calib.get_camera_labels():
            cam = calib.get_camera_calib(label)
            if cam is not None:
                cameras.append(calibration_record(cam))

    streams = []
    frames = []  # (capture ns, source index, stream index, frame index)
    for si, (source, provider, selected) in enumerate(sources):
        for ki, (key, label, sid) in enumerate(selected):
            n = provider.get_num_data(sid)
            if args.max_frames > 0:
                n = min(n, args.max_frames)
            streams.append({"source": source, "stream_id": key, "label": label, "frames": n})
            for i in range(n):
                _, rec = provider.get_image_data_by_index(sid, i)
                frames.append((int(rec.capture_timestamp_ns), si, ki, i))
    frames.sort()

    device = {
        "type": "device",
        "tool": "vrs_export.py",
        "projectaria_tools": tools_version(),
        "vrs": os.path.abspath(args.vrs),
        "depth_vrs": os.path.abspath(args.depth) if args.depth else None,
        "device_subtype": calib.get_device_subtype() if calib is not None else None,
        "calibrations": cameras,
        "streams": streams,
    }
    write_json(out, device)
    written = 0
    if not args.info:
        import numpy as np

        for t_ns, si, ki, i in frames:
            source, provider, selected = sources[si]
            key, label, sid = selected[ki]
            image, rec = provider.get_image_data_by_index(sid, i)
            a = np.ascontiguousarray(image.to_numpy_array())
            if a.dtype == np.uint8:
                dtype = "u8"
            elif a.dtype == np.uint16:
                dtype = "u16"
            else:
                fail(f"{source} stream {key} ({label}) frame {i}: unsupported pixel type {a.dtype}")
            a = a.astype(a.dtype.newbyteorder("<"), copy=False)
            channels = 1 if a.ndim == 2 else int(a.shape[2])
            data = a.tobytes()
            header = {
                "type": "frame",
                "source": source,
                "stream_id": key,
                "label": label,
                "index": i,
                "capture_timestamp_ns": t_ns,
                "exposure_ns": int(round(float(getattr(rec, "exposure_duration", 0.0)) * 1e9)),
                "frame_number": int(getattr(rec, "frame_number", -1)),
                "width": int(a.shape[1]),
                "height": int(a.shape[0]),
                "channels": channels,
                "dtype": dtype,
                "nbytes": len(data),
            }
            write_json(out, header)
            out.write(data)
            written += 1
    write_json(out, {"type": "end", "frames": written})
    out.flush()
    return 0


def tools_version():
    try:
        from importlib.metadata import version

        return version("projectaria-tools")
    except Exception:  # noqa: BLE001 - the version is informative only
        return "unknown"


def write_json(out, record):
    out.write(json.dumps(record, separators=(",", ":")).encode("utf-8"))
    out.write(b"\n")


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
