"""scenekbd --source rosbag:FILE.bag (issue 16): bags written here with the
rosbag Python API from examples/scenes/blocks_stack.json rendered by
scenekb-render replay to the renderer's truth (objects within 3 cm
of the truth's centres, its on/2 pair), read over MQI. No master is needed.

1. The openni2 layout (rgb8, 16UC1 mm, CameraInfo, /tf world ->
   camera_rgb_optical_frame), with one depth image recorded out of order:
   the summary counts it.
2. The TUM RGB-D benchmark's layout (--ros-topics tum): /camera/rgb/image_color,
   /camera/depth/image in 32FC1 metres with NaN for no depth, stamped 10 ms
   after the color (approximate-time pairing), frame ids with a leading slash
   (/world, /openni_rgb_optical_frame) on /tf.
3. Bad input: a missing bag, and a bag without the topics (the error lists
   the bag's topics and the presets), stop scenekbd at start-up (exit 2).
"""
import os
import re
import signal
import subprocess
import sys
import tempfile
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import ros_helpers as rh  # noqa: E402
from scenekb_daemon import ScenekbDaemon, find_scenekbd, remove_work_dir, report  # noqa: E402

rh.skip_without_ros()

import rosbag  # noqa: E402
import rospy  # noqa: E402
from std_msgs.msg import String  # noqa: E402

REPEATS = 3  # the 8 rendered frames, three times over (24 frames)


def write_bag(path, frames, layout):
    """The frames as a bag; returns the last color stamp (seconds)."""
    tum = layout == "tum"
    camera = "/openni_rgb_optical_frame" if tum else rh.CAMERA_FRAME
    topics = (("/camera/rgb/image_color", "/camera/depth/image", "/camera/rgb/camera_info")
              if tum else ("/camera/rgb/image_raw", "/camera/depth_registered/image_raw",
                           "/camera/rgb/camera_info"))
    last = 0.0
    with rosbag.Bag(path, "w") as bag:
        for k in range(REPEATS * len(frames)):
            f = frames[k % len(frames)]
            t = 100.0 + 0.1 * k
            stamp, depth_stamp = rospy.Time.from_sec(t), rospy.Time.from_sec(t + (0.01 if tum else 0))
            bag.write("/tf", rh.tf_msg(f, stamp, parent="/world" if tum else "world",
                                       child=camera), stamp)
            bag.write(topics[2], rh.info_msg(f, stamp, camera), stamp)
            bag.write(topics[0], rh.color_msg(f, stamp, "rgb8", camera), stamp)
            bag.write(topics[1], rh.depth_msg(f, depth_stamp, "32FC1" if tum else "16UC1", camera),
                      depth_stamp)
            if not tum and k == 10:  # a late depth image from frame 3
                old = rospy.Time.from_sec(100.0 + 0.3)
                bag.write(topics[1], rh.depth_msg(frames[3], old, "16UC1"), depth_stamp)
            last = t
    return last


def replay(bag, extra, last_stamp, truth, failures, what):
    args = ["--source", f"rosbag:{bag}", "--ros-world-frame", "world", "--scenario", "tabletop",
            "--no-learn", "--perception-nice", "0"] + extra
    t0 = time.time()
    with ScenekbDaemon(args=args) as d:
        with d.mqi() as mqi, mqi.create_thread() as kb:
            deadline = time.time() + 60
            stamp = -1.0
            while time.time() < deadline:
                a = kb.query("now(T), stamp(T, S)")
                stamp = float(a[0]["S"]) if a else -1.0
                if stamp >= last_stamp - 1e-6:
                    break
                time.sleep(0.1)
            rh.check(failures, stamp >= last_stamp - 1e-6,
                     f"{what}: replayed to the last frame (stamp {stamp}, want {last_stamp})")
            objects, ons = rh.beliefs(kb)
            print(f"{what}: believed {objects}, on {ons} ({time.time() - t0:.1f} s)")
            bad = rh.match_truth(objects, ons, truth)
            failures.extend(f"{what}: {b}" for b in bad)
            rh.check(failures, not bad, f"{what}: the truth's objects and on/2 pair")
        d.process.send_signal(signal.SIGTERM)
        d.process.wait(20)
        return d.log()


def start_error(args):
    r = subprocess.run([find_scenekbd(), "--listen", "127.0.0.1:0"] + args, capture_output=True,
                       text=True, timeout=60)
    return r.returncode, r.stderr + r.stdout


def main():
    work = tempfile.mkdtemp(prefix="scenekb_ros_bag_")
    failures = []
    t_start = time.time()
    try:
        # No master anywhere near: a bag needs none.
        rh.apply_env(rh.ros_env(work, rh.free_port()))
        frames, truth = rh.rendered_frames(work)
        openni = os.path.join(work, "openni2.bag")
        last = write_bag(openni, frames, "openni2")
        tum = os.path.join(work, "tum.bag")
        write_bag(tum, frames, "tum")
        print(f"rendered and wrote two bags in {time.time() - t_start:.1f} s")

        log = replay(openni, [], last, truth, failures, "openni2 bag")
        m = re.search(r"rosbag source .*?: (\d+) color \+ (\d+) depth messages, (\d+) frames, "
                      r"(\d+) color images unpaired, (\d+) messages out of order", log)
        rh.check(failures, m is not None, f"summary line: {m.group(0) if m else log[-1500:]}")
        if m:
            n = REPEATS * len(frames)
            rh.check(failures, (int(m.group(1)), int(m.group(2))) == (n, n + 1),
                     f"{n} color + {n + 1} depth messages counted")
            rh.check(failures, int(m.group(5)) == 1, "the late depth image is counted out of order")
        rh.check(failures, "no ROS master" not in log, "a bag replay needs no master")

        replay(tum, ["--ros-topics", "tum"], last, truth, failures, "TUM-layout bag")

        rc, err = start_error(["--source", f"rosbag:{work}/missing.bag"])
        rh.check(failures, rc == 2 and "missing.bag: no such bag file" in err,
                 f"missing bag: exit 2, named ({rc}: {err.strip()[-200:]})")
        other = os.path.join(work, "other.bag")
        with rosbag.Bag(other, "w") as bag:
            bag.write("/chatter", String(data="hi"), rospy.Time.from_sec(1.0))
        rc, err = start_error(["--source", f"rosbag:{other}"])
        rh.check(failures, rc == 2 and "/chatter (std_msgs/String)" in err and "--ros-topics" in err,
                 f"bag without the topics: exit 2, lists its topics ({rc}: {err.strip()[-300:]})")
    finally:
        remove_work_dir(work)
    print(f"test time {time.time() - t_start:.1f} s")
    report(failures)


if __name__ == "__main__":
    main()
