# Parameters of vo_node (ros2 run sginit_ros vo_node --ros-args --params-file params.yaml).
# The same tree is read by `sginit run --config` and equals the code's defaults
# (sginit_ros/config.py; a test keeps them in agreement).
vo_node:
  ros__parameters:
    device: cpu              # cpu | cuda | cuda:N
    engine_threads: 0        # torch CPU threads of the engine; 0 = auto (1 in vo_node)
    background_mapping: true # live with frontend.mapping_schedule inline: optimise keyframes on a second thread whenever it can, Odometry first
    replay_bag: ''           # a rosbag2 path: replay it instead of subscribing
    replay_rate: 0.0         # 0 = as fast as possible, every frame; 1.0 = real time
    record_out: ''           # a new MCAP bag to record the outputs to
    input:
      image_topic: /camera/image_raw
      camera_info_topic: /camera/camera_info
      compressed: false      # true: sensor_msgs/CompressedImage on image_topic
      queue_size: 4          # frames waiting for the worker thread
      warmup_queue_size: 30  # with frontend.max_mapping_lag >= 0: frames held while a map session starts
      max_stamp_jump_s: 10.0 # refuse a frame stamped this much after the previous one (0 = no limit)
    frames:                  # REP 105
      odom_frame: odom
      camera_frame: ''       # empty: the images' header frame_id (else camera_optical_frame)
      base_frame: ''         # empty: publish the camera pose
      base_from_camera: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]  # T_base_cam: x y z qx qy qz qw
      publish_tf: true
    frontend:
      image_height: 192      # working resolution (K is scaled with the resize)
      image_width: 640
      crop_center_y: -1.0    # >= 0: crop other aspect ratios to the working one, rows centred here (fraction)
      ba_downsample: 8       # BA grid = working resolution / 8
      motion_threshold: 2.4  # mean flow in BA-grid pixels that makes a keyframe
      mapped_motion_threshold: 0.0  # > 0: the same once the warm-up is mapped (0: motion_threshold)
      max_keyframe_gap: 4    # a moving camera gets a keyframe at least every 4 frames
      min_keyframe_gap: 1    # after the warm-up, at most one keyframe per N frames (1 = no cap; 3 suits slow platforms)
      warmup_keyframes: 8
      window_keyframes: 12   # keyframes optimised together; older ones are frozen
      edge_radius: 1         # a new keyframe connects to this many previous ones
      init_edge_radius: 3    # warm-up graph: all pairs |i - j| <= 3
      init_iterations: 8     # update rounds of the warm-up
      update_iterations: 2   # update rounds per new keyframe
      ba_iterations: 2       # Gauss-Newton iterations per round
      huber_px: 0.5          # Huber threshold of the BA flow residuals (BA-grid px; 0 = least squares)
      flow_preset: medium    # DIS preset of the update operator
      motion_filter_preset: auto  # DIS preset deciding keyframes; auto: medium for sginit, else ultrafast
      flow_threads: 0        # edges the update operator measures at once, and the BA step's threads (0 = auto: 2 in batch runs, 1 in vo_node)
      flow_prewarp: true     # recomputed edges: DIS measures the residual against the image warped by the estimate
      flow_residual_preset: ''  # DIS preset of those residual looks ('' = flow_preset)
      fb_sigma: 0.5          # forward-backward consistency scale (px)
      photo_sigma: 12.0      # photometric error scale (grey levels)
      flow_recompute_px: 0.25  # recompute an edge's flow when its induced flow moved this much (BA px)
      flow_recompute_window: 2  # only edges touching the newest 2 keyframes are recomputed (0 = all)
      final_global_ba: false  # sginit run: a denser BA over the last session's keyframes at the end
      global_ba_keyframes: 200  # newest keyframes in that BA
      global_ba_edge_radius: 2  # its edges: every pair up to this many keyframes apart
      global_ba_rounds: 3     # rounds of (flow measured afresh from the estimate -> BA)
      global_ba_iterations: 4  # Gauss-Newton iterations per round
      global_ba_reuse_px: 0.0  # > 0: round 1 keeps the window's flow of an edge whose induced flow moved less (BA px)
      keyframe_removal_px: 0.0  # > 0: drop a keyframe whose neighbours are < 2x this apart
      mapping_schedule: auto    # pipelined (keyframe k optimised beside the tracker, applied when k+1 is made) | inline | auto: inline
      defer_depth_prior: true  # background mapping: a new keyframe's DepthNet runs on the mapper thread
      max_pending_keyframes: 1  # background mapping: up to this many waiting keyframes are mapped one per round
      max_mapping_lag: 0  # background mapping: track() waits while more keyframes are with the mapper (-1: never)
      min_valid_fraction: 0.02  # tracking is lost below this share of confident pixels
      keyframe_photo_error: 9.0  # median grey-level error of the motion-filter flow that forces a keyframe
      two_view_guess: true  # new keyframes start from an essential-matrix pose (else the initializer's)
      two_view_rotation: true  # with a PoseNet pose: its rotation from the essential matrix instead
      flow_guess_min_px: 0.0  # after a keyframe the motion filter starts from the priors' flow only if this long (BA px)
      # these five act only where DepthNet gave a keyframe its depth (sginit, depth_only, warm-up of sginit_warmup_only);
      # off: they failed on lowtexture and kitti_seq_a, or on urban drives not chosen on (docs/RESULTS.md)
      map_depth_start: false  # after the warm-up a new keyframe's depth starts from the last keyframe's map depth splatted in, DepthNet row-scaled to it where none lands
      warmup_flow_guess: false  # the motion filter starts from the priors' induced flow in the warm-up too
      warmup_depth_scale: false  # the warm-up's steps searched to DepthNet's scale (photometric), whose ratio the anchor holds
      depth_prior_weight: 0.0  # alpha of the DBA residual pulling inverse depth towards DepthNet's (0 = off)
      depth_scale_weight: 0.0  # beta of the DBA's depth-scale prior: holds each keyframe's depth at the priors' scale (0 = off)
      scale_anchor_gain: -1.0  # 0-1: each window BA's map is rescaled by this power of its scale drift against DepthNet's (0 = off; -1 = auto: 0.05 for sginit, else 0)
      covariance_flow_sigma_px: 1.0  # flow noise per unit confidence (BA px): scales the pose covariance
      covariance_scale_sigma: 0.002  # relative scale change of each keyframe step, kept from then on (a random walk)
      covariance_scale_turn_sigma: 0.4  # and more of it per radian the step turns
      covariance_heading_sigma: 0.1  # heading uncertainty of each keyframe step per radian it turns
    init:
      mode: default          # default | default_cv | sginit | sginit_warmup_only | depth_only | pose_only | posenet_only
      priors_path: ''        # priors checkpoint (priors modes; empty: the shipped one)
      priors_precision: auto  # fp32 | bf16 | auto: bf16 on a CPU with native bf16 (AVX512-BF16 or AMX), else fp32
      priors_runtime: auto    # torch | onnxruntime | openvino | auto: CPU fp32 onnxruntime, CPU bf16 openvino, CUDA torch
    output:
      path_max_length: 1024
      trajectory_dir: trajectories
      publish_depth: true
    scale:
      camera_height_m: 0.0   # > 0: the camera's height above the road (m): metric trajectories and depth
    foxglove:                # a live view for Foxglove (ws://HOST:PORT)
      enabled: false
      host: 127.0.0.1        # loopback only; 0.0.0.0 to serve other machines
      port: 8765
