# The uwrecon node suite under `ros2 launch` (for users with ROS 2 installed; the nodes themselves
# need no ROS installation). The same suite as uwrecon_launch.sh:
#
#   ros2 launch launch_scripts/uwrecon.launch.yaml bin:=$PWD/target/release
#   ros2 launch launch_scripts/uwrecon.launch.yaml bin:=$PWD/target/release play_bag:=true bag:=$PWD/bags/dive_jpeg.mcap
#   ros2 launch launch_scripts/uwrecon.launch.yaml bin:=... params:=/path/to/my_params.yaml namespace:=/rov1
#   ros2 launch launch_scripts/uwrecon.launch.yaml bin:=... play_bag:=true bag:=... use_sim_time:=true
#
# Each node reads its documented defaults (params/*.yaml) and then the `params` file, which may
# hold sections for any node (enhance_node:, keyframe_node:, nerf_node:, /**:).
launch:
  - arg:
      name: bin
      default: target/release
      description: folder of the node binaries (cargo build --release --workspace --bins)
  - arg:
      name: params
      default: $(dirname)/params/overrides.yaml
      description: a params file applied over the defaults
  - arg:
      name: namespace
      default: /
      description: namespace of the suite
  - arg:
      name: play_bag
      default: "false"
      description: also replay `bag` with bag_play
  - arg:
      name: bag
      default: ""
      description: the bag to replay (with play_bag:=true)
  - arg:
      name: rate
      default: "1.0"
      description: bag_play speed factor
  - arg:
      name: use_sim_time
      default: "false"
      description: the nodes stamp with the bag's time on /clock (bag_play publishes it at 100 Hz)
  - executable:
      cmd: $(var bin)/enhance_node --ros-args -r __ns:=$(var namespace) --params-file $(dirname)/params/enhance.yaml --params-file $(var params) -p use_sim_time:=$(var use_sim_time)
      name: enhance_node
      output: screen
  - executable:
      cmd: $(var bin)/keyframe_node --ros-args -r __ns:=$(var namespace) --params-file $(dirname)/params/keyframe.yaml --params-file $(var params) -p use_sim_time:=$(var use_sim_time)
      name: keyframe_node
      output: screen
  - executable:
      cmd: $(var bin)/nerf_node --ros-args -r __ns:=$(var namespace) --params-file $(dirname)/params/nerf.yaml --params-file $(var params) -p use_sim_time:=$(var use_sim_time)
      name: nerf_node
      output: screen
  - executable:
      cmd: $(var bin)/bag_play $(var bag) --rate $(var rate) --delay 2 --clock 100 --topic-prefix $(var namespace) --ros-args -r __ns:=$(var namespace)
      name: bag_play
      output: screen
      if: $(var play_bag)
