# Parameters of enhance_node (and of `uwrecon enhance --config`), with their defaults.
# Any node name works with `/**:`; values out of range are rejected at start with a message.
enhance_node:
  ros__parameters:
    # Every node also takes rerun_url (stream to a rerun viewer, e.g.
    # rerun+http://127.0.0.1:9876/proxy) and rerun_save (record to FILE.rrd); both empty: off; and
    # diagnostics_period_s (status on /diagnostics every so many seconds, default 1; 0: off)
    # and use_sim_time (stamp with the time on /clock, default false).
    # Carry state across frames (video); false = every frame on its own.
    temporal: true
    # Weight of the new frame in the temporal smoothing, (0, 1].
    temporal_weight: 0.25
    # Histogram distance (0-1) above which a frame is a scene cut and the state restarts.
    scene_cut_threshold: 0.35
    # Statistical color correction (paper eq. 1).
    color_correction: true
    # Targets of the color correction: balance (keep the frame's brightness, stretch weak
    # channels to the strongest) or paper (eq. 1: mean 127.5, standard deviation 127.5/mu).
    color_mode: balance
    # mu of eq. 1 (paper mode), > 0.
    mu: 2.5
    # CLAHE on CIELAB lightness.
    clahe: true
    # CLAHE tiles across and down, 1-64 each (the paper mentions 4x4).
    clahe_tiles: [8, 8]
    # CLAHE clip limit as in OpenCV, > 0.
    clahe_clip: 1.2
    # Bayesian Retinex illumination adjustment with gamma (paper eqs. 6-7).
    retinex: true
    # gamma of eq. 6, > 0 (> 1 brightens dark regions).
    gamma: 1.2
    # l1 weight on reflectance gradients, >= 0.
    retinex_alpha: 0.005
    # l2 weight on illumination gradients (in low-resolution pixels), > 0.
    retinex_beta: 2.0
    # Alternating iterations, 1-20.
    retinex_iterations: 2
    # Longest side of the image the illumination is solved on, 8-1024 px.
    retinex_max_side: 64
