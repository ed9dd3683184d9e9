#!/usr/bin/env python3
"""doc/rviz.png: RViz with rviz/yolo_store.rviz under Xvfb, showing the map of the TUM
fr1_desk run (every frame through the real detector and lifting), one frame's coloured
cloud, its camera image and TF.

    source .build/setup.bash && python3 tools/rviz_screenshot.py [out.png] [frame]

The desk has no fruit or balls, so for the picture ``mouse`` is added to the sphere
classes (everything else is config/object_map.yaml).
"""
import os
import signal
import subprocess
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, 'test'))

from yolo_store.storage.local_server import LocalServer, free_port  # noqa: E402


def main():
    out = sys.argv[1] if len(sys.argv) > 1 else os.path.join(ROOT, 'doc', 'rviz.png')
    frame_index = int(sys.argv[2]) if len(sys.argv) > 2 else 300
    os.environ.update(ROS_MASTER_URI='http://localhost:%d' % free_port(), ROS_HOSTNAME='localhost')
    procs = [subprocess.Popen(['roscore', '-p', os.environ['ROS_MASTER_URI'].rsplit(':', 1)[1]],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)]
    server = LocalServer().start()
    try:
        import rosgraph
        while not rosgraph.is_master_online():
            time.sleep(0.1)
        import rospy
        import tf2_ros
        from catkin.find_in_workspaces import find_in_workspaces
        from geometry_msgs.msg import TransformStamped
        from sensor_msgs.msg import Image, PointCloud2
        from std_msgs.msg import Header

        from helpers import shared_data
        from tum_detections import tum_pom_arrays
        from yolo_store.conversions import tum
        from yolo_store.conversions.cloud import arrays_to_cloud, depth_to_xyz
        from yolo_store.detection.detector import Detector, draw_detections
        from yolo_store.conversions.image import rgb_to_image
        from yolo_store.storage.history import ArrayHistory

        store = ArrayHistory(server.uri)
        for array in tum_pom_arrays(step=1):
            store.insert(array)
        rospy.init_node('rviz_screenshot', disable_signals=True)
        exe = find_in_workspaces(['libexec'], project='yolo_store', path='object_map_node', first_match_only=True)[0]
        procs.append(subprocess.Popen([exe, '__name:=object_map', '_mongodb_uri:=' + server.uri,
                                       '_sphere_classes:=[apple, orange, sports ball, mouse]'],
                                      start_new_session=True))
        folder = shared_data('tum_fr1_desk')
        frame = tum.read_frames(folder)[frame_index]
        p, q = tum.Trajectory.load(os.path.join(folder, 'groundtruth.txt')).pose_at(frame.stamp)
        t = TransformStamped()
        t.header.frame_id, t.child_frame_id = 'map', 'head_rgbd_sensor_rgb_frame'
        (t.transform.translation.x, t.transform.translation.y, t.transform.translation.z) = p
        (t.transform.rotation.x, t.transform.rotation.y, t.transform.rotation.z, t.transform.rotation.w) = q
        tf_pub = tf2_ros.StaticTransformBroadcaster()
        rgb = tum.load_rgb(frame.rgb_path)
        xyz = depth_to_xyz(tum.load_depth(frame.depth_path), **tum.TUM_FR1_INTRINSICS)
        cloud_pub = rospy.Publisher('hsrb/head_rgbd_sensor/depth_registered/rectified_points', PointCloud2,
                                    queue_size=1, latch=True)
        image_pub = rospy.Publisher('yolo/detections_image', Image, queue_size=1, latch=True)
        drawn = draw_detections(rgb, Detector().detect(rgb))
        display = ':%d' % (90 + os.getpid() % 9)
        procs.append(subprocess.Popen(['Xvfb', display, '-screen', '0', '1200x900x24'], start_new_session=True))
        time.sleep(2)
        env = dict(os.environ, DISPLAY=display)
        procs.append(subprocess.Popen(['rviz', '-d', os.path.join(ROOT, 'rviz', 'yolo_store.rviz')], env=env,
                                      stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True))
        for _ in range(18):  # RViz needs a while to start under software rendering
            header = Header(stamp=rospy.Time.now(), frame_id='head_rgbd_sensor_rgb_frame')
            t.header.stamp = header.stamp
            tf_pub.sendTransform(t)
            cloud_pub.publish(arrays_to_cloud(xyz, rgb, header))
            image_pub.publish(rgb_to_image(drawn, header, 'rgb8'))
            time.sleep(1)
        subprocess.run(['import', '-window', 'root', out], env=env, check=True)
        print('wrote', out)
    finally:
        for proc in reversed(procs):
            os.killpg(proc.pid, signal.SIGINT)
        for proc in reversed(procs):
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
        server.cleanup()


if __name__ == '__main__':
    main()
