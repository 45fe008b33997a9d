# Parameters of the panoimager node (see panoimager_ros/ros/config.py for each field).
# Keyed "/**" so the file applies whatever the node's name and namespace
# (ros2 run panoimager_ros panoimager_node --ros-args -r __ns:=/robot1 --params-file this.yaml).
# Topic names are relative: they resolve in the node's namespace (/robot1/camera/pano/image_raw).
/**:
  ros__parameters:
    image_topics: ["camera/pano/image_raw"]    # ERP panorama topics (Image or CompressedImage), relative
    compressed: "auto"                          # auto | true | false (ROS booleans accepted)
    slam_status_topic: "slam/status"            # SLAM health topic, relative
    slam_status_type: "string"                  # string | bool | odometry | diagnostics
    slam_failure_states: ["NOT_INITIALIZED", "INITIALIZING", "LOST"]
    slam_diagnostic_name: ""                    # diagnostics: status name to watch ("" = any)
    slam_init_timeout: 10.0                     # s of SLAM silence while panoramas arrive = failure (0 = off)
    num_panoramas: 4                            # keyframes per job (3-6)
    min_rotation_deg: 20.0                      # minimum yaw between kept frames
    trigger_policy: "on_failure"                # on_failure | manual
    cooldown_s: 30.0                            # minimum time between automatic jobs
    output_dir: "$ROS_HOME/panoimager"          # jobs go to output_dir/job_N/ ($ROS_HOME: ~/.ros when unset)
    world_frame_id: "panoimager_map"            # frame of the published map (z up, REP-103)
    camera_frame_id: "panoimager_camera"        # frame of the rendered image (the camera's body frame, on TF)
    odom_topic: ""                              # nav_msgs/Odometry: metric scale, gravity, TF map -> odom ("" = none)
    base_from_camera: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]  # camera body frame in the odometry child frame: tx ty tz qx qy qz qw
    camera_height: 0.0                          # metres of the camera above the floor: scale without odometry (0 = unknown)
    publish_tf: true                            # broadcast world_frame_id -> odom and -> camera_frame_id on /tf
    preset: "fast"                              # fast | default | quality
    prior: "classical"                          # classical | da3 | vggt | oracle
    completion: "warp_inpaint"                  # warp_inpaint | diffusion | none
    qos_image: "auto"                           # auto (match the publishers) | reliable | best_effort | sensor_data
    qos_depth: 10                               # history depth of the image subscriptions (1-100)
    qos_status: "auto"                          # auto (match the publishers) | reliable | best_effort | sensor_data
    pipeline_overrides: [""]                    # extra pipeline settings, "key=value" (as panoimager refine --set)
    render_height: 256                          # ERP render published on ~/rendered/image
    arrival_height: 0                           # rows frames are downscaled to on arrival (0 = pipeline max_pano_height)
    max_decoded_pixels: 33554432                # larger (or compressed images decoding larger) are refused: 8192x4096
    decode_queue: 4                             # frames waiting for decoding; when full the oldest is dropped
    decode_threads: 2                           # threads decoding frames off the executor (1-8)
    max_frame_rate: 10.0                        # frames/s per topic decoded for keyframe selection (0 = all)
