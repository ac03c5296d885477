# Parameters of nerf_node and of the NeRF (uw_nerf), with their defaults. nerf_node reads this
# file (`--ros-args --params-file nerf.yaml -p name:=value`); `uwrecon train --config` and
# `uwrecon run --config` read the same section and ignore the node's own settings (the first
# block). Unknown names and values out of range are rejected with their name.
nerf_node:
  ros__parameters:
    # Every node also takes rerun_url (stream to a rerun viewer, e.g.
    # rerun+http://127.0.0.1:9876/proxy) and rerun_save (record to FILE.rrd); both empty: off; and
    # diagnostics_period_s (status on /diagnostics every so many seconds, default 1; 0: off)
    # and use_sim_time (stamp with the time on /clock, default false).
    # --- the node ---
    # NeRF backend: auto (a hardware GPU through wgpu when there is one, else the CPU; a
    # software adapter such as lavapipe is never picked), cpu, or gpu (the best adapter,
    # software ones included; the node fails to start without one). The backend in use is
    # logged and sent in nerf/status.
    backend: auto
    # Checkpoint file (written atomically); empty: no checkpoints. Relative paths are relative
    # to the node's working directory.
    checkpoint_path: nerf_node/checkpoint.uwnerf
    # Seconds between checkpoints while training (0: only at shutdown).
    checkpoint_interval_s: 60.0
    # Resume from checkpoint_path when it exists (an unreadable one is moved aside to
    # CHECKPOINT.unreadable and training starts afresh).
    resume: true
    # Renders per second from the latest keyframe's pose on nerf/render and nerf/depth
    # (0: only on request). They take at most a fifth of the training thread's time: a render
    # that took d seconds delays the next one by at least 4 d.
    render_rate_hz: 0.5
    # Resolution of those renders, fraction of the keyframe's, (0, 1].
    render_scale: 0.5
    # Renders (periodic and requested) through the water (true) or of the water-free scene
    # (false): the render through the water with the water fitted to the keyframes taken out,
    # as a restored frame is (restore_max_gain), once a fit is in use (publish_restored with
    # restore_water: fit); before that, the object field's color without attenuation and
    # backscatter, divided by its opacity along the ray. Black where nothing is hit.
    render_water: true
    # With each periodic render, also publish the latest keyframe with the water taken out on
    # nerf/restored (rgb8, full resolution): J = (I/g - B_inf*(1 - exp(-b_b*r)))*exp(b_d*r), with
    # the NeRF's distance r (rendered at render_scale), the water (restore_water) and the
    # keyframe's exposure gain g, then denoised (restore_denoise). The water is the raw water
    # only when keyframe_node is fed raw frames (the usual chain feeds it camera/enhanced; see
    # README, "Restore from a model trained on the raw frames"). Beside it nerf/restored_confidence
    # (mono8, the same header): 255 where a pixel is fully restored, 0 where it is the observed
    # keyframe, a blend in between (restore_max_gain).
    publish_restored: false
    # Where that water comes from: fit = fitted to the keyframes with the NeRF's depth (each
    # surface point one color from every keyframe that sees it, the gains from pairs of
    # keyframes that see a point at the same range; as `uwrecon restore --water fit` does with
    # a whole bag), refitted every water_refit_interval_s; until a fit is good enough (too few
    # surface points seen by 4 or more keyframes early on, or see
    # water_fit_min_depth_agreement), the NeRF's own water. model = the NeRF's own
    # medium and water color (restores the colors far less well: README, "The water medium and
    # uwrecon restore").
    restore_water: fit
    # Seconds from the start of one water refit to the next, (0, 1e7]. A refit renders the depth of
    # up to water_fit_max_keyframes keyframes, one between two training steps, within a fifth
    # of the time, then fits (every keyframe seeding points).
    water_refit_interval_s: 30.0
    # Most keyframes in a water fit, an even sample of those held (4-1000).
    water_fit_max_keyframes: 64
    # A water fit is used only when the NeRF's depth agrees between the keyframes (within 3 %)
    # at this share or more of the projections of its surface points into other keyframes,
    # 0-1, and when, fitted to half the keyframes, it predicts the other half better than the
    # NeRF's own water (on the bundled dive the agreement is 28-39 % in the first 80 s, 46-58 %
    # later; 17-28 % in turbid water, where fits still restored better than the NeRF's water).
    # Occlusions lower it on rugged ground. A channel whose veiling
    # light ends at its bound (the ranges do not pin its saturation down) is restored only
    # within the ranges the fit saw (up to 1.5 times the farthest, with falling confidence).
    water_fit_min_depth_agreement: 0.15
    # With restore_water: model, divide each restored keyframe by its exposure relative to the
    # model first (one gain, fitted to a render through the water at its pose, within
    # [1/2, 2]), so that auto-exposure flicker is not restored with the scene. With fit, the
    # gains come from the fit.
    restore_exposure: true
    # Total-variation denoising of the restored frames, weight this many times each channel's
    # estimated noise (exp(b_a*r) amplifies the sensor noise, most in red), 0-20; 0 = off.
    restore_denoise: 2.0
    # Largest gain exp(b_d*r) a channel is restored with, 1-1000: beyond it (far pixels, red
    # first) a pixel is blended towards the observed keyframe, fully at twice the gain, rather
    # than amplify noise and the water's error into invented colour.
    restore_max_gain: 8.0
    # Resolution of renders asked for on nerf/render_request, fraction of the latest
    # keyframe's, (0, 1].
    request_scale: 1.0
    # Render requests waiting at most (1-64); the oldest is dropped beyond.
    max_pending_requests: 4
    # nerf/status messages per second, (0, 100].
    status_rate_hz: 1.0
    # Keyframes waiting for the trainer at most (1-10000); more are dropped and counted.
    keyframe_queue: 64
    # Frame of the keyframe poses and render requests (keyframe_node's world_frame); keyframes
    # and requests in another frame are rejected (an empty frame_id counts as this one).
    world_frame: odom
    # With poses.enabled: the frame of the refined poses, published as map_frame -> world_frame
    # on /tf (REP-105) and as the frame of nerf/path (a frame other than world_frame).
    map_frame: map
    # With poses.enabled: /tf and nerf/path messages per second, [0, 100] (0 = none).
    pose_rate_hz: 1.0
    # Cut the survey into tiles once it leaves its first one: each tile a model of its own,
    # those out of view frozen into the tile folder beside the checkpoint (checkpoint_path
    # without its extension, plus .tiles). Needs a checkpoint_path.
    submaps: true
    # Side of a tile, metres, [1, 10000].
    tile_size_m: 20.0
    # A tile also takes keyframes looking this far outside it, metres, [0, tile_size_m / 2).
    tile_overlap_m: 5.0
    # Most tiles in memory, [1, 64]; beyond, the least recently used is frozen to disk (a tile
    # of the default model takes about half a GiB).
    max_active_tiles: 2
    # --- the model and its training ---
    # Model the water (per-channel attenuation and backscatter, SeaThru-NeRF style): the object
    # field then holds the water-free scene. false: plain compositing with a learned water
    # color as background.
    medium: true
    # Density (per metre) of the untrained field: 3 m of water pass 74% of the light at 0.1.
    initial_density: 0.1
    grid:
      # Levels L of the multiresolution hash encoding.
      levels: 16
      # Features per level F: 1, 2, 4 or 8.
      features_per_level: 2
      # log2 of the entries per level T (19: 2^19 entries, 4 MiB per level).
      log2_table_size: 19
      # Coarsest resolution N_min, cells per scene_scale_m.
      base_resolution: 16.0
      # Finest resolution N_max, cells per scene_scale_m (2048 at 16 m: 7.8 mm cells).
      max_resolution: 2048.0
      # Metres one grid unit spans (the coarsest cell is scene_scale_m / base_resolution).
      # The grid is hashed at every level: the scene has no bounds and may grow anywhere.
      scene_scale_m: 16.0
    march:
      # Nearest distance along a ray, metres.
      near_m: 0.2
      # Farthest distance: the underwater visibility, metres.
      far_m: 20.0
      # Step growth with distance (dt = t * cone_angle), Instant-NGP's cone stepping.
      cone_angle: 0.015625
      # Smallest step, metres.
      min_step_m: 0.04
      # Most samples per ray, 1-4096.
      max_samples_per_ray: 256
      # Marching stops once the occupancy grid's transmittance estimate is below this.
      stop_transmittance: 1.0e-5
      # Compositing stops once the network's transmittance is below this.
      min_transmittance: 1.0e-4
    occupancy:
      # Cell size of the occupancy grid, metres (cells exist where a keyframe looked).
      cell_m: 0.25
      # Decay of a cell's density estimate per update, (0, 1]. Instant-NGP's 0.95 made the
      # grid shrink during long runs on the bundled dive (views worse after 300 s); 0.97 kept it
      # for seed 0 (other seeds needed the slower medium_learning_rate_factor too).
      decay: 0.97
      # A cell stays occupied while sigma * min_step_m exceeds min(threshold, mean).
      threshold: 0.01
      # Training steps between occupancy updates, >= 1.
      update_interval: 16
      # Cells evaluated per update besides the occupied and never evaluated ones: how fast a
      # dropped cell that the field fills again comes back (16384 let the grid shrink during
      # training more often on the bundled dive; see README, "Long training").
      random_cells_per_update: 65536
      # Most cells (5 bytes each).
      max_cells: 8000000
    train:
      # Samples through the network aimed at per step (the ray count adapts).
      samples_per_step: 65536
      # Fewest and most rays per step.
      min_rays_per_step: 512
      max_rays_per_step: 8192
      # On a hardware GPU, these instead (at most half what the adapter's buffers hold; 0 keeps
      # samples_per_step); a software adapter such as lavapipe keeps the two above.
      gpu_samples_per_step: 262144
      gpu_max_rays_per_step: 65536
      # Adam.
      learning_rate: 0.01
      # The water medium's 6 parameters learn at learning_rate times this, (0, 1000]: at 1 they
      # barely moved while the object field learnt the water as a fog; at 10 one seed in four
      # collapsed on the bundled dive (see README, "Long training").
      medium_learning_rate_factor: 3.0
      beta1: 0.9
      beta2: 0.99
      epsilon: 1.0e-15
      # The rate is multiplied by lr_decay_factor every lr_decay_interval steps after
      # lr_decay_start, and never falls below lr_min_factor * learning_rate.
      lr_decay_start: 1000
      lr_decay_interval: 1000
      lr_decay_factor: 0.5
      lr_min_factor: 0.05
      # Huber loss delta (colors in [0, 1]).
      huber_delta: 0.1
      # Weight of SeaThru-NeRF's transmittance (accuracy) loss, >= 0: pushes the object
      # transmittance along each ray to 0 or 1, so the water is left to the medium instead of
      # being learnt as a fog (0: off).
      transmittance_loss: 0.0
      # Weight of mip-NeRF 360's distortion loss on the object weights, >= 0 (per metre of
      # spread): pulls each ray's object weights into a short stretch (0: off; it scored worse
      # on the bundled dive, docs/nerf.md).
      distortion_loss: 0.0
      # Most keyframes kept (1-100000); beyond, the most redundant one is evicted.
      max_keyframes: 300
      # Learn an exposure per keyframe (one gain per color channel on its training rays), so
      # that auto-exposure, light flicker and white balance are not learnt into the scene as
      # fog in front of each camera. Renders use the keyframes' mean exposure (the gains'
      # geometric mean is held at 1; each gain stays between 1/20 and 20).
      exposure: true
      # Seed of initialization and ray sampling.
      seed: 0
    # Pose refinement (docs/poses.md): a rotation and translation correction per keyframe,
    # learnt with the field (CPU backend) by Gauss-Newton steps, held to odometry by two priors.
    poses:
      # Learn the corrections.
      enabled: false
      # Steps of the field alone before the poses learn.
      warmup_steps: 300
      # The training rays give pose gradients every this many steps (they cost about a fifth
      # of a step on the CPU), >= 1.
      gradient_interval: 3
      # Each correction takes a Gauss-Newton step on its gathered gradients every this many
      # steps, >= 1.
      solve_interval: 30
      # Coarse-to-fine annealing of the hash grid (BARF): the finer levels fade in over the
      # first anneal_steps steps (0 = off), anneal_start_levels (>= 1) on from the start.
      anneal_steps: 0
      anneal_start_levels: 4
      # Levenberg-Marquardt damping (the matrix's diagonal times 1 + this), >= 0.
      damping: 0.5
      # Largest step of one solve (metres, radians).
      max_step_translation_m: 0.02
      max_step_rotation_rad: 0.005
      # Weight of the priors against the rays' log-likelihood, >= 0.
      prior_weight: 1.0
      # Take the sigma of the prior holding each keyframe to odometry from the odometry's
      # covariance (the keyframe's camera_pose_covariance), per axis, where it has one.
      prior_from_covariance: true
      # Sigma of that prior for keyframes (or axes) without a covariance.
      prior_translation_m: 0.3
      prior_rotation_rad: 0.05
      # That prior counts in full once per this many seconds of trajectory; a keyframe with a
      # shorter share of time (half the gaps to its neighbours) carries that fraction of it.
      # 0: every keyframe carries all of it.
      absolute_prior_interval_s: 1.0
      # Keyframes that follow the last anchor in time by less than this (seconds) follow it:
      # their correction is interpolated between the anchors around them instead of learnt,
      # their rays move those anchors, and only anchors carry priors and loops (dense
      # keyframes, few unknowns). 0: every keyframe is an anchor.
      anchor_interval_s: 0.8
      # Sigma per sqrt(second) of the change of the correction between keyframes.
      relative_translation_m: 0.02
      relative_rotation_rad: 0.005
      # Odometry faster than this between two keyframes (m/s) has jumped (a reset or a
      # fault): the relative prior does not tie those two.
      max_odometry_speed_mps: 3.0
      # A correction beyond these has diverged: its keyframe is dropped.
      max_translation_m: 1.0
      max_rotation_rad: 0.3
      # Loop constraints: a keyframe is registered against an earlier one that sees the same
      # seabed (through the field's depth), and the relative pose found ties the two.
      loops:
        enabled: true
        # Least time between the two keyframes (s), farthest apart their cameras (m) and
        # largest angle between their optical axes (rad).
        min_gap_s: 10.0
        max_distance_m: 2.0
        max_angle_rad: 0.6
        # Registrations per pose solve (each renders a depth image at depth_scale), the
        # steps after which a held pair is registered again (0 = once), and those after
        # which a refused pair is tried again (0 = never).
        registrations_per_solve: 4
        refresh_steps: 0
        retry_steps: 150
        depth_scale: 0.25
        # Median radius smoothing that depth, as a fraction of its width (0 = none).
        depth_smoothing: 0.2
        # Sigma of a loop (metres, radians).
        translation_m: 0.08
        rotation_rad: 0.025
        # Weight of the rays' term in the pose solve while loops are held, in [0, 1].
        ray_weight: 0.0
        # Steps after the last loop registered at which the rays return at full weight (with
        # the rays' step bounds) to align overlapping keyframes finely (0 = never).
        polish_after_steps: 0
        # Largest step of one pose solve while loops are held (metres, radians).
        max_step_translation_m: 0.1
        max_step_rotation_rad: 0.02
        # A registration moving the camera further than this is refused (m, rad).
        max_shift_m: 0.5
        max_turn_rad: 0.1
        # Each pair is registered both ways and refused when the two disagree by more than
        # this (m, rad; max_disagreement_m 0 = one way only, the default; 0.3 was measured).
        max_disagreement_m: 0.0
        max_disagreement_rad: 0.06
        # Scale of a loop's robust (Cauchy) weight in the solve, in σ of the loop: a loop r σ
        # from the current corrections keeps 1 / (1 + r²/c²) of its weight (0: full weight).
        robust_scale: 3.0
