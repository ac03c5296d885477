# Parameters of keyframe_node, with their defaults. Values out of range are rejected at start.
keyframe_node:
  ros__parameters:
    # Every node also takes rerun_url (stream to a rerun viewer, e.g.
    # rerun+http://127.0.0.1:9876/proxy) and rerun_save (record to FILE.rrd); both empty: off; and
    # diagnostics_period_s (status on /diagnostics every so many seconds, default 1; 0: off)
    # and use_sim_time (stamp with the time on /clock, default false).
    # Largest odometry gap (seconds) an image stamp may be interpolated across.
    max_odom_gap: 0.2
    # Odometry poses kept (50 Hz odometry: 60 s), 2-1000000.
    odom_buffer: 3000
    # Images kept while waiting for odometry, camera_info or the camera mount, 1-1000
    # (the oldest is dropped, counted and logged once).
    image_queue: 30
    # base_link -> camera_optical_frame as [x, y, z, qx, qy, qz, qw], used when /tf_static has
    # no chain from the odometry child frame to the image frame; empty = wait for /tf_static.
    camera_mount: []
    # Frame of the keyframe poses and of the path.
    world_frame: odom
    selection:
      # Minimum camera displacement from the last keyframe, metres, > 0.
      min_translation: 0.05
      # Minimum viewing-axis rotation from the last keyframe, radians, > 0 (0.087 = 5 deg).
      min_rotation: 0.087
      # Score weights: w1 sharpness, w2 displacement, 1 - w1 - w2 rotation.
      w1: 0.5
      w2: 0.3
      # A frame less sharp than this fraction of its neighbours' median sharpness is blurred,
      # (0, 1].
      blur_ratio: 0.65
      # Recent frames (the neighbours) the blur test and the reference sharpness come from,
      # 5-1000.
      history: 10
      # Coverage bound: once the camera has gone this far along its path (metres, > 0) or this
      # long (seconds, > 0) without a keyframe, the sharpest blurred frame since the last one
      # (far enough from it) is taken.
      max_gap_m: 0.5
      max_gap_s: 2.0
      # Candidates compared before the best becomes a keyframe, 1-100 (1: every candidate).
      window: 1
      # Most keyframes per second, > 0.
      max_rate_hz: 5.0
      # Most keyframes in all, then selection stops (logged once); 0: no limit, selection goes
      # on for the whole dive (nerf_node keeps its own budget, train.max_keyframes).
      max_keyframes: 0
