# Parameters to change, applied over the documented defaults in enhance.yaml, keyframe.yaml and
# nerf.yaml (the launchers pass this file last). Sections: enhance_node, keyframe_node,
# nerf_node, or /** for every node. For example:
#
# nerf_node:
#   ros__parameters:
#     checkpoint_path: /data/dive42/nerf.uwnerf
#     render_rate_hz: 1.0
# keyframe_node:
#   ros__parameters:
#     selection:
#       min_translation: 0.2
{}
