# play_tum: a TUM RGB-D sequence published as the HSR's head camera.
# data (the sequence folder) is set by the launch file.
mode: lockstep            # lockstep: next frame after the mapping node's timing message; realtime: sequence pace x rate
rate: 1.0                 # realtime speed factor (also how fast /clock runs between lock-step frames)
max_frames: 0             # 0 = the whole sequence
start_frame: 0
map_frame: map
camera_frame: head_rgbd_sensor_rgb_frame
cloud_topic: hsrb/head_rgbd_sensor/depth_registered/rectified_points
image_topic: hsrb/head_rgbd_sensor/rgb/image_rect_color
camera_info_topic: hsrb/head_rgbd_sensor/rgb/camera_info
depth_image_topic: ""     # e.g. hsrb/head_rgbd_sensor/depth_registered/image_rect_raw; empty = not published
timing_topic: timing
# Depth PNG value / depth_scale = metres; the intrinsics the depth is registered to. These suit
# every TUM RGB-D sequence (fr1, fr2, fr3). A camera.yaml in the sequence folder with some of
# these keys overrides them, and the launch arguments (~camera_override/<key>) override both.
depth_scale: 5000.0
fx: 525.0
fy: 525.0
cx: 319.5
cy: 239.5
max_pose_gap: 0.1         # s; frames farther than this from ground-truth samples are skipped
lockstep_timeout: 5.0     # s to wait for a frame's timing message before going on
first_frame_timeout: 60.0 # s for the first frame (detector start-up)
lockstep_node: object_mapping  # only timing messages of this node count (the map node reports too); "" = any
frames_in_flight: 2       # lock-step: frames published and not yet acknowledged (1: one at a time)
wait_for_subscribers: 30.0  # s to wait for min_subscribers cloud subscribers before the first frame (0: don't)
min_subscribers: 1        # e.g. 2 with rosbag record beside the mapping node
publish_clock: true
linger: 0.0               # s to stay up after the last frame (clock running); -1 = until shut down
progress: true            # progress bar (frames, fps, ETA) on stderr
wait_for: []              # services or topics that must exist before the first frame (e.g. [yolo/detect, database/store])
wait_for_timeout: 120.0   # s; then the player warns and starts anyway
