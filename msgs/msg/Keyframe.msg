# A keyframe selected by keyframe_node: an enhanced image with its camera pose.
# header.stamp is the image stamp; header.frame_id is the world frame of camera_pose (odom).
std_msgs/Header header
# Enhanced image (rgb8), as published on camera/enhanced.
sensor_msgs/Image image
# Intrinsics of the camera that took the image.
sensor_msgs/CameraInfo camera_info
# Pose of camera_optical_frame in the world frame (x right, y down, z forward).
geometry_msgs/Pose camera_pose
# Variance of the Laplacian of the luminance over its squared mean (higher is sharper; the same
# at any exposure).
float64 sharpness
# Normalized importance score used for selection (see DESIGN.md errata).
float64 score
# Running index of this keyframe (0 for the first).
uint32 index
# Covariance of camera_pose in the world frame, row-major 6x6 as in
# geometry_msgs/PoseWithCovariance (x, y, z, then rotation about x, y, z): the odometry's
# variances at the image stamp, moved to the camera by the mount's lever arm (diagonal only).
# All zeros: the odometry gave none.
float64[36] camera_pose_covariance
