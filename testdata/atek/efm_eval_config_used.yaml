# ATEK AriaSyntheticEnvironment_efm_eval_config.yaml with the overrides
# of make_shards.py CONFIG_OVERRIDES applied (written by make_shards.py)
atek_config_name: efm_eval
camera_temporal_subsampler:
  main_camera_label: camera-rgb
  time_domain: DEVICE_TIME
  main_camera_target_freq_hz: 10.0
  sample_length_in_num_frames: 20
  stride_length_in_num_frames: 10
processors:
  rgb:
    selected: true
    sensor_label: camera-rgb
    time_domain: DEVICE_TIME
    tolerance_ns: 10000000
    undistort_to_linear_cam: false
    target_camera_resolution:
    - 240
    - 240
    rescale_antialias: false
    rotate_image_cw90deg: false
  slam_left:
    selected: true
    sensor_label: camera-slam-left
    tolerance_ns: 10000000
    time_domain: DEVICE_TIME
    target_camera_resolution:
    - 320
    - 240
    rescale_antialias: false
  slam_right:
    selected: true
    sensor_label: camera-slam-right
    tolerance_ns: 10000000
    time_domain: DEVICE_TIME
    target_camera_resolution:
    - 320
    - 240
    rescale_antialias: false
  mps_traj:
    selected: true
    tolerance_ns: 10000000
  mps_semidense:
    selected: true
    tolerance_ns: 10000000
  rgb_depth:
    selected: false
    depth_stream_type_id: '214'
    tolerance_ns: 10000000
    time_domain: DEVICE_TIME
    convert_zdepth_to_dist: false
    unit_scaling: 0.001
  efm_gt:
    selected: true
    tolerance_ns: 10000000
    category_mapping_field_name: category
wds_writer:
  prefix_string: ''
  max_samples_per_shard: 8
  remove_last_tar_if_not_full: false
