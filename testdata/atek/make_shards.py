#!/usr/bin/env python3
"""Make ATEK WebDataset test shards from an egovox-sim scene, with ATEK's own code.

What runs unchanged (projectaria-atek 1.0.0): the factory
`create_general_atek_preprocessor_from_conf` with ATEK's `efm_eval` config,
`AtekDataPathsProvider`, `EfmSampleBuilder`, `AriaCameraProcessor`,
`MpsTrajProcessor` (projectaria_tools' MPS reader), `MpsSemiDenseProcessor`
(pandas reader of the MPS csv.gz files), `EfmGtProcessor`/`Obb3GtProcessor`
(projectaria_tools' AriaDigitalTwinDataProvider reading ADT-layout GT files),
`CameraTemporalSubsampler`, `GeneralAtekPreprocessor.process_all_samples` and
`AtekWdsWriter` (webdataset.ShardWriter).

What is replaced: only `projectaria_tools.core.data_provider.create_vrs_data_provider`,
the VRS reader. The scene has no VRS file; `SimVrsDataProvider` below serves the
scene's image folders and calibration.json with the subset of the VRS data provider
API that ATEK calls. The camera calibrations it returns are real projectaria_tools
`CameraCalibration` objects, so rescaling / T_device_camera / projection params are
computed by projectaria_tools as for a real recording.

What is converted (files, written into a raw folder laid out like ADT/AEO so that
ATEK's own path discovery finds them):
  trajectory.csv                 -> closed_loop_trajectory.csv (copied, already MPS format)
  semidense_points.csv.gz        -> mps/slam/semidense_points.csv.gz (copied)
  semidense_observations.csv.gz  -> mps/slam/semidense_observations.csv.gz (copied)
  gt_scene_obbs.csv + object_instances_to_classes.json
                                 -> 3d_bounding_box.csv, scene_objects.csv, instances.json (ADT)
  instances/ slam_*_instances/   -> 2d_bounding_box.csv (ADT; per frame and camera the
                                    instances with >= VIS_MIN_PIXELS mask pixels)
  (nothing)                      -> video.vrs / depth_images.vrs: small JSON placeholders
                                    naming the scene folder, opened by SimVrsDataProvider
  ATEK repo data/ase_to_atek.csv -> ase_to_atek.csv (category mapping file, embedded below)

Usage (see README.md; the committed shards are seed 1, 3 s):
  egovox sim --seed 1 --seconds 3 --out scratch/scene_1
  python3 make_shards.py --scene scratch/scene_1 --seq sim_seed1 \
      --out testdata/atek [--with-depth] [--skip-begin-seconds S] [--raw-dir DIR]
  or let it run the simulator:  --egovox target/release/egovox --seed 1 --seconds 3
"""

import argparse
import bisect
import csv
import json
import logging
import os
import shutil
import subprocess
import sys
import tempfile

import numpy as np
from PIL import Image

# ATEK's EFM3D evaluation preprocessing config, verbatim from
# facebookresearch/ATEK @ d00df4db3cd2d417df033265b060082e79492461
# data/atek_data_store_confs/AriaSyntheticEnvironment_efm_eval_config.yaml
# (the yaml files are not shipped in the projectaria-atek 1.0.0 wheel).
ATEK_EFM_EVAL_CONFIG_YAML = """\
atek_config_name: "efm_eval"
camera_temporal_subsampler:
  main_camera_label: "camera-rgb"
  time_domain: "DEVICE_TIME"
  main_camera_target_freq_hz: 10.0
  sample_length_in_num_frames: 20
  stride_length_in_num_frames: 10
processors:
  rgb:
    selected: true
    sensor_label: "camera-rgb"
    time_domain: "DEVICE_TIME"
    tolerance_ns: 10_000_000
    undistort_to_linear_cam: false  # if set, undistort to a linear camera model
    target_camera_resolution: [240, 240] # if set, rescale to [image_width, image_height]
    rescale_antialias: false # to be consistent with cv2
    rotate_image_cw90deg: false # if set, rotate image by 90 degrees clockwise
  slam_left:
    selected: true
    sensor_label: "camera-slam-left"
    tolerance_ns: 10_000_000
    time_domain: "DEVICE_TIME"
    target_camera_resolution: [320, 240] # if set, rescale to [image_width, image_height]
    rescale_antialias: false # to be consistent with cv2
  slam_right:
    selected: true
    sensor_label: "camera-slam-right"
    tolerance_ns: 10_000_000
    time_domain: "DEVICE_TIME"
    target_camera_resolution: [320, 240] # if set, rescale to [image_width, image_height]
    rescale_antialias: false # to be consistent with cv2
  mps_traj:
    selected: true
    tolerance_ns: 10_000_000
  mps_semidense:
    selected: true
    tolerance_ns: 10_000_000
  rgb_depth:
    selected: true
    depth_stream_type_id: "214" # 214 for ASE data
    # depth_stream_id: "345-1" # 345-1 for ADT data
    tolerance_ns: 10_000_000
    time_domain: "DEVICE_TIME"
    convert_zdepth_to_dist: false
    unit_scaling: 0.001 # for ADT and ASEv1 data, convert from mm to meters
  efm_gt:
    selected: true
    tolerance_ns : 10_000_000
    category_mapping_field_name: category # {prototype_name, category}
wds_writer:
  prefix_string: ""
  max_samples_per_shard: 8
  remove_last_tar_if_not_full: true
"""

# The only config changes (all through ATEK's config, see README.md):
#  - processors.rgb_depth.selected = false: the depth member is 20x1x240x240 float32
#    (4.6 MB per sample, uncompressed), too large for the test data budget.
#    --with-depth keeps it (for inspection runs, not for committed shards).
#  - wds_writer.remove_last_tar_if_not_full = false: with max 8 samples per shard
#    and 2-4 samples, ATEK would delete the only (not full) shard.
CONFIG_OVERRIDES = {
    "processors.rgb_depth.selected": False,
    "wds_writer.remove_last_tar_if_not_full": False,
}

# ATEK's ASE -> ATEK taxonomy, verbatim from facebookresearch/ATEK @ d00df4d
# data/ase_to_atek.csv (not shipped in the wheel). Passed as ATEK's
# `category_mapping_file`, keyed by instances.json `category`
# (config: category_mapping_field_name: category).
ASE_TO_ATEK_CSV = """\
ASE Category Name,ATEK Category Name,ATEK Category Id
chair,chair,1
lamp,lamp,2
picture_frame_or_painting,picture,3
sofa,sofa,4
table,table,5
bed,bed,6
pillow,pillow,7
window,window,8
mirror,mirror,10
cabinet,cabinet,9
rug,floor mat,11
ottoman,chair,1
shelf,shelves,12
plant_or_flower_pot,plant,13
dresser,dresser,14
vase,vase,15
cart,cart,17
clothes_rack,clothes_rack,18
container_or_basket,container,16
bench,chair,1
ladder,ladder,19
exercise_weight,exercise_weight,20
fan,fan,21
container,container,16
storage_furniture,cabinet,9
air_conditioner,air_conditioner,22
mount,mount,23
jar,jar,24
floor_mat,floor mat,11
mattress,bed,6
sitting_furniture,chair,1
clock,clock,25
tent,tent,26
electronic_device,electronic_device,27
sleeping,bed,6
battery_charger,battery_charger,28
cutlery,cutlery,29
"""

# egovox-sim writes EFM3D class names (efm3d ase_sem_name_to_id.csv). ASE's own
# instance categories (what ase_to_atek.csv is keyed by) differ for two of them.
EFM_TO_ASE_CATEGORY = {
    "picture_frame": "picture_frame_or_painting",
    "flower_pot": "plant_or_flower_pot",
}

# Aria stream ids (as in real Aria VRS files) used by the stand-in provider and in
# 2d_bounding_box.csv.
STREAM_IDS = {
    "camera-rgb": "214-1",
    "camera-slam-left": "1201-1",
    "camera-slam-right": "1201-2",
}
DEPTH_STREAM_ID = "214-8"  # ASE depth stream type 214 (config: depth_stream_type_id "214")

# Stand-in image record values the simulator does not record.
STANDIN_EXPOSURE_S = 0.005
STANDIN_GAIN = 1.0

# An instance is listed in 2d_bounding_box.csv for a camera and frame when it covers
# at least this many pixels of that camera's instance mask (egovox-sim's own RGB
# visibility rule: ASE's 100 px at 704x704, scaled).
VIS_MIN_PIXELS = 12

log = logging.getLogger("make_shards")


# --------------------------------------------------------------------------------------
# Stand-in for projectaria_tools' VRS data provider
# --------------------------------------------------------------------------------------
class _ImageData:
    def __init__(self, array):
        self._array = array

    def to_numpy_array(self):
        return self._array


class _DeviceCalibration:
    def __init__(self, origin_label):
        self._origin_label = origin_label

    def get_origin_label(self):
        return self._origin_label


class SimVrsDataProvider:
    """The parts of projectaria_tools' VrsDataProvider that ATEK 1.0.0 calls, served from
    an egovox-sim scene folder: get_stream_id_from_label, get_all_streams,
    get_sensor_calibration(..).camera_calibration(), get_device_calibration()
    .get_origin_label(), get_timestamps_ns, get_nominal_rate_hz, get_index_by_time_ns,
    get_image_data_by_index."""

    def __init__(self, placeholder_path):
        from projectaria_tools.core import calibration
        from projectaria_tools.core.sophus import SE3
        from projectaria_tools.core.stream_id import StreamId

        with open(placeholder_path) as f:
            desc = json.load(f)
        self.kind = desc["kind"]  # "video" or "depth"
        self.scene = desc["scene"]
        with open(os.path.join(self.scene, "calibration.json")) as f:
            calib = json.load(f)
        with open(os.path.join(self.scene, "sim_metadata.json")) as f:
            meta = json.load(f)
        self.origin_label = calib["device_frame"]
        n = int(meta["num_frames"])
        t0 = int(meta["first_frame_ns"])
        dt = int(meta["frame_period_ns"])
        self.timestamps = [t0 + i * dt for i in range(n)]
        self.rate_hz = 1e9 / dt

        self.streams = {}  # str(stream id) -> dict
        for cam in calib["cameras"]:
            label = cam["label"]
            q = cam["T_device_camera"]["q_wxyz"]
            T = SE3.from_quat_and_translation(
                float(q[0]), np.array(q[1:4], dtype=np.float64),
                np.array(cam["T_device_camera"]["t"], dtype=np.float64))
            assert cam["model"] == "FISHEYE624"
            cc = calibration.CameraCalibration(
                label, calibration.CameraModelType.FISHEYE624,
                np.array(cam["params"], dtype=np.float64), T,
                int(cam["width"]), int(cam["height"]), float(cam["valid_radius"]),
                float(cam["max_solid_angle"]), cam["serial"])
            if self.kind == "video":
                sid = STREAM_IDS[label]
                folder, pattern = cam["image_folder"], cam["image_pattern"]
            else:
                if label != "camera-rgb":
                    continue
                sid = DEPTH_STREAM_ID
                folder, pattern = cam["depth_folder"], "depth%07d.png"
            self.streams[sid] = dict(label=label, calib=cc, folder=folder,
                                     pattern=pattern, stream_id=StreamId(sid))

    def _s(self, stream_id):
        return self.streams[str(stream_id)]

    def get_all_streams(self):
        return [s["stream_id"] for s in self.streams.values()]

    def get_stream_id_from_label(self, label):
        for s in self.streams.values():
            if s["label"] == label:
                return s["stream_id"]
        return None

    def get_sensor_calibration(self, stream_id):
        from projectaria_tools.core import calibration
        return calibration.SensorCalibration(self._s(stream_id)["calib"])

    def get_device_calibration(self):
        return _DeviceCalibration(self.origin_label)

    def get_timestamps_ns(self, stream_id, time_domain):
        self._s(stream_id)
        return list(self.timestamps)

    def get_nominal_rate_hz(self, stream_id):
        self._s(stream_id)
        return self.rate_hz

    def get_index_by_time_ns(self, stream_id, time_ns, time_domain,
                             time_query_options=None):
        ts = self.timestamps
        i = bisect.bisect_left(ts, time_ns)
        if i == 0:
            return 0
        if i >= len(ts):
            return len(ts) - 1
        return i if ts[i] - time_ns < time_ns - ts[i - 1] else i - 1

    def get_image_data_by_index(self, stream_id, index):
        from projectaria_tools.core import sensor_data
        s = self._s(stream_id)
        path = os.path.join(self.scene, s["folder"], s["pattern"] % index)
        with Image.open(path) as im:
            if self.kind == "depth":
                arr = np.array(im).astype(np.uint16)  # uint16 mm, like the ASE depth VRS
            elif s["label"] == "camera-rgb":
                arr = np.array(im.convert("RGB"))  # [H, W, 3] uint8
            else:
                arr = np.array(im.convert("L"))  # [H, W] uint8
        rec = sensor_data.ImageDataRecord()
        rec.capture_timestamp_ns = self.timestamps[index]
        rec.frame_number = index
        rec.exposure_duration = STANDIN_EXPOSURE_S
        rec.gain = STANDIN_GAIN
        return (_ImageData(arr), rec)


def install_vrs_standin():
    from projectaria_tools.core import data_provider

    def create_vrs_data_provider(path):
        return SimVrsDataProvider(path)

    data_provider.create_vrs_data_provider = create_vrs_data_provider


# --------------------------------------------------------------------------------------
# Scene folder -> ADT/AEO-like raw folder
# --------------------------------------------------------------------------------------
def _mask_boxes(mask, min_pixels):
    """{instance: (xmin, xmax, ymin, ymax, pixels)} for instance ids > 0 in a mask."""
    out = {}
    ids, counts = np.unique(mask, return_counts=True)
    for inst, cnt in zip(ids.tolist(), counts.tolist()):
        if inst == 0 or cnt < min_pixels:
            continue
        ys, xs = np.nonzero(mask == inst)
        out[inst] = (int(xs.min()), int(xs.max()), int(ys.min()), int(ys.max()), cnt)
    return out


def build_raw_folder(scene, raw, with_depth):
    os.makedirs(os.path.join(raw, "mps", "slam"), exist_ok=True)
    with open(os.path.join(scene, "calibration.json")) as f:
        calib = json.load(f)
    with open(os.path.join(scene, "sim_metadata.json")) as f:
        meta = json.load(f)
    with open(os.path.join(scene, "object_instances_to_classes.json")) as f:
        classes = {int(k): v for k, v in json.load(f).items()}

    # VRS placeholders, opened by SimVrsDataProvider.
    with open(os.path.join(raw, "video.vrs"), "w") as f:
        json.dump({"kind": "video", "scene": os.path.abspath(scene)}, f)
    depth_placeholder = os.path.join(raw, "depth_images.vrs")
    if with_depth:
        with open(depth_placeholder, "w") as f:
            json.dump({"kind": "depth", "scene": os.path.abspath(scene)}, f)
    elif os.path.exists(depth_placeholder):
        os.remove(depth_placeholder)

    # MPS files are already in MPS formats.
    shutil.copyfile(os.path.join(scene, "trajectory.csv"),
                    os.path.join(raw, "closed_loop_trajectory.csv"))
    for name in ("semidense_points.csv.gz", "semidense_observations.csv.gz"):
        shutil.copyfile(os.path.join(scene, name), os.path.join(raw, "mps", "slam", name))

    # 3D GT: efm3d OBB csv (centre pose + full sizes) -> ADT static objects, object
    # frame at the box centre, AABB = +-size/2.
    rows = []
    with open(os.path.join(scene, "gt_scene_obbs.csv")) as f:
        for r in csv.DictReader(f):
            rows.append(r)
    with open(os.path.join(raw, "scene_objects.csv"), "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["object_uid", "timestamp[ns]", "t_wo_x[m]", "t_wo_y[m]", "t_wo_z[m]",
                    "q_wo_w", "q_wo_x", "q_wo_y", "q_wo_z"])
        for r in rows:
            w.writerow([r["instance"], -1, r["tx_world_object"], r["ty_world_object"],
                        r["tz_world_object"], r["qw_world_object"], r["qx_world_object"],
                        r["qy_world_object"], r["qz_world_object"]])
    with open(os.path.join(raw, "3d_bounding_box.csv"), "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["object_uid", "timestamp[ns]", "p_local_obj_xmin[m]",
                    "p_local_obj_xmax[m]", "p_local_obj_ymin[m]", "p_local_obj_ymax[m]",
                    "p_local_obj_zmin[m]", "p_local_obj_zmax[m]"])
        for r in rows:
            sx, sy, sz = (float(r["scale_x"]), float(r["scale_y"]), float(r["scale_z"]))
            w.writerow([r["instance"], -1, repr(-sx / 2), repr(sx / 2), repr(-sy / 2),
                        repr(sy / 2), repr(-sz / 2), repr(sz / 2)])

    # instances.json (ADT layout); `category` in ASE terms so that ATEK's
    # ase_to_atek.csv maps it; category_uid = the efm3d sem_id from the OBB csv.
    sem_ids = {int(r["instance"]): int(r["sem_id"]) for r in rows}
    instances = {}
    for inst in sorted(classes):
        efm_name = classes[inst]
        instances[str(inst)] = {
            "instance_id": inst,
            "instance_name": f"{efm_name}_{inst}",
            "prototype_name": efm_name,
            "category": EFM_TO_ASE_CATEGORY.get(efm_name, efm_name),
            "category_uid": sem_ids.get(inst, -1),
            "motion_type": "static",
            "instance_type": "object",
            "rigidity": "rigid",
            "rotational_symmetry": {"is_annotated": False},
            "canonical_pose": {"up_vector": [0, 0, 1], "front_vector": [1, 0, 0]},
        }
    with open(os.path.join(raw, "instances.json"), "w") as f:
        json.dump(instances, f, indent=2)

    # 2D GT from the instance masks of each camera.
    n = int(meta["num_frames"])
    t0 = int(meta["first_frame_ns"])
    dt = int(meta["frame_period_ns"])
    with open(os.path.join(raw, "2d_bounding_box.csv"), "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["stream_id", "object_uid", "timestamp[ns]", "x_min[pixel]",
                    "x_max[pixel]", "y_min[pixel]", "y_max[pixel]",
                    "visibility_ratio[%]"])
        for cam in calib["cameras"]:
            sid = STREAM_IDS[cam["label"]]
            for i in range(n):
                path = os.path.join(scene, cam["instance_folder"], "instance%07d.png" % i)
                with Image.open(path) as im:
                    mask = np.array(im).astype(np.int64)
                for inst, (x0, x1, y0, y1, _cnt) in sorted(
                        _mask_boxes(mask, VIS_MIN_PIXELS).items()):
                    w.writerow([sid, inst, t0 + i * dt, x0, x1, y0, y1, 1.0])

    mapping = os.path.join(raw, "ase_to_atek.csv")
    with open(mapping, "w") as f:
        f.write(ASE_TO_ATEK_CSV)
    return mapping


# --------------------------------------------------------------------------------------
def main():
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scene", help="egovox-sim scene folder (made by `egovox sim`)")
    ap.add_argument("--egovox", help="egovox binary; with --seed/--seconds runs the sim")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--seconds", type=float, default=3.0)
    ap.add_argument("--seq", default="sim_seed1", help="sequence name = output sub-folder")
    ap.add_argument("--out", default=os.path.dirname(os.path.abspath(__file__)))
    ap.add_argument("--raw-dir", help="where to write the converted raw folder "
                    "(default: a temporary folder)")
    ap.add_argument("--skip-begin-seconds", type=float, default=0.0,
                    help="set ATEK's camera_temporal_subsampler.skip_begin_seconds (unset "
                    "in efm_eval; not used for the committed shards)")
    ap.add_argument("--with-depth", action="store_true",
                    help="keep ATEK's rgb_depth processor (not for committed shards)")
    args = ap.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")

    tmp = tempfile.mkdtemp(prefix="atek_make_shards_")
    scene = args.scene
    if scene is None:
        if not args.egovox:
            ap.error("give --scene, or --egovox to run the simulator")
        scene = os.path.join(tmp, f"scene_{args.seed}")
        cmd = [args.egovox, "sim", "--seed", str(args.seed), "--seconds",
               str(args.seconds), "--out", scene]
        log.info("running %s", " ".join(cmd))
        subprocess.run(cmd, check=True)
    raw = args.raw_dir or os.path.join(tmp, "raw", args.seq)
    os.makedirs(raw, exist_ok=True)
    mapping = build_raw_folder(scene, raw, args.with_depth)

    # Replace the VRS reader, then run ATEK unchanged.
    install_vrs_standin()
    from omegaconf import OmegaConf
    from atek.data_preprocess.genera_atek_preprocessor_factory import (
        create_general_atek_preprocessor_from_conf,
    )

    conf = OmegaConf.create(ATEK_EFM_EVAL_CONFIG_YAML)
    overrides = dict(CONFIG_OVERRIDES)
    if args.with_depth:
        overrides["processors.rgb_depth.selected"] = True
    if args.skip_begin_seconds > 0:
        overrides["camera_temporal_subsampler.skip_begin_seconds"] = args.skip_begin_seconds
    for key, value in overrides.items():
        OmegaConf.update(conf, key, value)
    out_dir = os.path.join(args.out, args.seq)
    if os.path.isdir(out_dir):
        for name in os.listdir(out_dir):
            if name.startswith("shards-") and name.endswith(".tar"):
                os.remove(os.path.join(out_dir, name))
    preprocessor = create_general_atek_preprocessor_from_conf(
        conf=conf,
        raw_data_folder=raw,
        sequence_name=args.seq,
        output_wds_folder=out_dir,
        output_viz_file=None,
        category_mapping_file=mapping,
    )
    num = preprocessor.process_all_samples(write_to_wds_flag=True, viz_flag=False)
    log.info("ATEK wrote %d samples to %s", num, out_dir)
    with open(os.path.join(args.out, "efm_eval_config_used.yaml"), "w") as f:
        f.write("# ATEK AriaSyntheticEnvironment_efm_eval_config.yaml with the overrides\n")
        f.write("# of make_shards.py CONFIG_OVERRIDES applied (written by make_shards.py)\n")
        f.write(OmegaConf.to_yaml(conf))
    if not args.raw_dir:
        shutil.rmtree(tmp, ignore_errors=True)
    return 0 if num > 0 else 1


if __name__ == "__main__":
    sys.exit(main())
