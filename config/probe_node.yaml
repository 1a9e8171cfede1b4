# probe_node parameters (defaults). Strings are quoted: YAML reads a bare y/n/on/off as a boolean.
# Run: ros2 run poseprobe_ros probe_node --ros-args --params-file config/probe_node.yaml
probe_node:
  ros__parameters:
    keyframe_mode: "stream"  # 'stream' (select keyframes) or 'views' (every paired frame)
    max_keyframes: 6  # keyframes kept at most
    device: "cpu"  # 'cpu' or 'cuda' (fixed at start-up)
    accept_confidence: 0.9  # a pose is published only at this confidence or above (fixed at start-up)
    probe_frame: "probe"  # frame_id of poses and the probe mesh
    output_dir: "poseprobe_results"  # folder ~/save writes the results into
    max_refine_steps: 30  # refinement steps after the latest keyframe; -1 = anytime, no end
    refine_chunk_steps: 20  # steps per refinement chunk (poses re-published between)
    min_views_to_refine: 2  # registered keyframes before refinement starts
    queue_size: 2  # paired frames waiting for the worker (stream mode)
    selection_period_s: 0.25  # least time between judged stream frames while refining
    render_period_s: 5.0  # least time between renders at the latest keyframe
    render_scale: 0.5  # live render resolution / keyframe resolution
    save_render_scale: 1.0  # ~/save renders/ resolution / view resolution
    scene_budget_s: 120.0  # ~/train_scene: training budget of the scene model (s)
    scene_downscale: 2  # ~/train_scene: scene model resolution = keyframes' / N
    pose_period_s: 0.5  # least time between pose re-publications inside a chunk
    mesh_period_s: 10.0  # least time between probe marker publications
    min_mask_fraction: 0.005  # probe area / image area for 'probe visible'
    min_sharpness: 5.0  # floor on the variance of the Laplacian (blur)
    relative_sharpness: 0.5  # blurred below this fraction of recent frames' median
    min_baseline_deg: 15.0  # median triangulation angle to the last keyframe
    min_matches: 30  # fewer matches to the last keyframe = overlap lost
    pair_buffer_size: 8  # stamps held waiting for their image or mask
    pair_buffer_mb: 160.0  # MiB of raw images held waiting
    pair_timeout_s: 2.0  # an unpaired image or mask is dropped after this
    camera_info_wait_s: 0.5  # wait for a same-stamp camera_info (per-frame infos)
    diagnostics_period_s: 1.0  # period of /diagnostics (fixed at start-up)
    arm_pose_topic: "/arm/flange_pose"  # T_base_flange (PoseStamped) of the arm cell (fixed at start-up)
    flange_frame: "tool0"  # frame_id of ~/hand_eye (T_flange_camera)
    arm_gap_periods: 3.0  # an image in a flange-pose gap longer than this many periods gets no arm pose
    arm_rot_sigma_deg: 0.05  # the arm's rotation accuracy (prior of the refinement)
    arm_trans_sigma_mm: 0.5  # the arm's translation accuracy (prior of the refinement)
    publish_tf_static: true  # the arm calibration on /tf_static too: flange -> camera, base -> probe (needs tf2_msgs; fixed at start-up)
    # image and probe_mask adapt to their publishers (reliable when every publisher is, else best_effort;
    # keep_last 5, volatile); an explicit override wins, e.g.:
    # qos_overrides./image.subscription.reliability: "best_effort"
    # qos_overrides./probe_mask.subscription.depth: 10
