"""A camera driver stand-in for the DDS tests: streams a KITTI-layout folder
as sensor_msgs/Image (rgb8) + CameraInfo at a fixed rate, then exits.
Stamps are STAMP_BASE + the folder's times, so a test can map them to frames."""
import argparse
import time

import rclpy
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import CameraInfo, Image

from sginit_ros.data.kitti import KittiOdometry

STAMP_BASE_NS = 1_000_000 * 1_000_000_000


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--root", required=True)
    ap.add_argument("--rate", type=float, default=10.0)
    ap.add_argument("--image-topic", default="/camera/image_raw")
    ap.add_argument("--info-topic", default="/camera/camera_info")
    ap.add_argument("--start-delay", type=float, default=2.0, help="seconds for discovery before streaming")
    args = ap.parse_args()
    source = KittiOdometry(args.root)
    frames = [source[i] for i in range(len(source))]
    rclpy.init()
    node = rclpy.create_node("sginit_test_camera")
    img_pub = node.create_publisher(Image, args.image_topic, qos_profile_sensor_data)
    info_pub = node.create_publisher(CameraInfo, args.info_topic, 10)
    time.sleep(args.start_delay)
    t0 = time.monotonic()
    for k, f in enumerate(frames):
        while time.monotonic() < t0 + k / args.rate:
            rclpy.spin_once(node, timeout_sec=0.002)
        ns = STAMP_BASE_NS + int(f.stamp_ns)
        h, w = f.image.shape[:2]
        info = CameraInfo(height=h, width=w)
        info.k = [float(v) for v in f.K.ravel()]
        info.header.stamp.sec, info.header.stamp.nanosec = ns // 1_000_000_000, ns % 1_000_000_000
        info.header.frame_id = "cam_optical"
        info_pub.publish(info)
        img = Image(height=h, width=w, encoding="rgb8", is_bigendian=0, step=w * 3)
        img.header = info.header
        img.data = f.image.tobytes()
        img_pub.publish(img)
    time.sleep(0.5)
    node.destroy_node()
    rclpy.shutdown()


if __name__ == "__main__":
    main()
