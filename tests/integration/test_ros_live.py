"""scenekbd --source ros against a real ROS 1 master (issue 16), no mocks.

1. scenekbd starts before the master: it says clearly that there is no ROS
   master (naming ROS_MASTER_URI) once, keeps serving MQI, and connects when
   rosmaster --core comes up on that port.
2. This script (a rospy node) publishes examples/scenes/blocks_stack.json
   rendered by scenekb-render as the openni2 driver's topics (rgb8 color,
   16UC1 depth in mm, CameraInfo) with the camera pose on /tf (world ->
   camera_rgb_optical_frame); first two color images with an unsupported
   encoding, which the log names once. scenekbd --ros-world-frame world
   believes the truth's objects within 3 cm of the truth's centres
   and its on/2 pair (read over MQI).
3. /scenekb/objects carries a box (frame world, the KB's id) per believed
   object and a label with id, type and confidence; /scenekb/changes carries
   each step's JSON diff, latched (a late subscriber gets the last one).
4. --facts with --ros: an object of the replay that goes is a DELETE marker.
"""
import json
import os
import re
import signal
import sys
import tempfile
import time
import xmlrpc.client

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import ros_helpers as rh  # noqa: E402
from scenekb_daemon import ScenekbDaemon, remove_work_dir, report  # noqa: E402

rh.skip_without_ros()

import rospy  # noqa: E402
from sensor_msgs.msg import CameraInfo, Image  # noqa: E402
from std_msgs.msg import String  # noqa: E402
from tf2_msgs.msg import TFMessage  # noqa: E402
from visualization_msgs.msg import Marker, MarkerArray  # noqa: E402


def wait_for(cond, timeout, step=0.05):
    deadline = time.time() + timeout
    while time.time() < deadline:
        if cond():
            return True
        time.sleep(step)
    return cond()


def main():
    work = tempfile.mkdtemp(prefix="scenekb_ros_live_")
    failures = []
    master = None
    t_start = time.time()
    try:
        frames, truth = rh.rendered_frames(work)
        print(f"rendered {len(frames)} frames in {time.time() - t_start:.1f} s")
        port = rh.free_port()
        env = rh.ros_env(work, port)
        rh.apply_env(env)
        args = ["--source", "ros", "--ros-world-frame", "world", "--scenario", "tabletop",
                "--no-learn", "--perception-nice", "0"]
        with ScenekbDaemon(args=args) as d:
            # 1. No master yet.
            rh.check(failures, wait_for(lambda: "no ROS master" in d.log(), 10),
                     "no master: the log says so")
            time.sleep(1.5)
            log = d.log()
            rh.check(failures, f"http://127.0.0.1:{port}" in log and "roscore" in log,
                     "the error names ROS_MASTER_URI and roscore")
            n = log.count("ros: no ROS master")
            rh.check(failures, n == 1, f"said once while retrying ({n} times)")
            with d.mqi() as mqi, mqi.create_thread() as kb:
                rh.check(failures, kb.query("true") is True, "serves MQI without a master")
            t_master = time.time()
            master = rh.RosMaster(env, work).start()
            rh.check(failures, wait_for(lambda: "connected to the ROS master" in d.log(), 10),
                     "connects once the master is up (retry)")
            print(f"connected {time.time() - t_master:.1f} s after the master started")

            # 2. Publish the rendered sequence.
            rospy.init_node("scenekb_test_publisher", anonymous=True, disable_signals=True)
            pub_color = rospy.Publisher("/camera/rgb/image_raw", Image, queue_size=2)
            pub_depth = rospy.Publisher("/camera/depth_registered/image_raw", Image,
                                        queue_size=2)
            pub_info = rospy.Publisher("/camera/rgb/camera_info", CameraInfo, queue_size=2)
            pub_tf = rospy.Publisher("/tf", TFMessage, queue_size=10)
            marker_arrays, changes = [], []
            rospy.Subscriber("/scenekb/objects", MarkerArray, marker_arrays.append)
            rospy.Subscriber("/scenekb/changes", String, lambda m: changes.append(m.data))
            rh.check(failures, wait_for(lambda: pub_color.get_num_connections() > 0 and
                                        pub_depth.get_num_connections() > 0, 15),
                     "scenekbd subscribes to the openni2 topics")

            def publish(k, t, encoding="rgb8"):
                f = frames[k % len(frames)]
                stamp = rospy.Time.from_sec(t)
                pub_tf.publish(rh.tf_msg(f, stamp))
                pub_info.publish(rh.info_msg(f, stamp))
                pub_color.publish(rh.color_msg(f, stamp, encoding))
                pub_depth.publish(rh.depth_msg(f, stamp, "16UC1"))

            t0 = time.time()
            for k in range(2):
                publish(k, t0 + 0.2 * k, "yuv422")
                time.sleep(0.2)
            with d.mqi() as mqi, mqi.create_thread() as kb:
                objects, ons, k = [], [], 2
                deadline = time.time() + 60
                while time.time() < deadline:
                    publish(k, time.time())
                    k += 1
                    time.sleep(0.25)
                    objects, ons = rh.beliefs(kb)
                    if not rh.match_truth(objects, ons, truth):
                        break
                print(f"published {k} frames in {time.time() - t0:.1f} s; believed {objects}, "
                      f"on {ons}")
                for f in rh.match_truth(objects, ons, truth):
                    failures.append(f)
                rh.check(failures, not rh.match_truth(objects, ons, truth),
                         "believes the truth's objects (within 3 cm) and on/2 pair")
            log = d.log()
            n_enc = len(re.findall(r"unsupported color encoding 'yuv422'", log))
            rh.check(failures, n_enc == 1,
                     f"unsupported encoding named in the log once ({n_enc} times)")

            # 3. Markers and changes.
            rh.check(failures, wait_for(lambda: marker_arrays and changes, 5),
                     f"markers ({len(marker_arrays)}) and changes ({len(changes)}) arrive")
            ids = {o[0] for o in objects}
            last = marker_arrays[-1] if marker_arrays else MarkerArray()
            boxes = [m for m in last.markers if m.type == Marker.CUBE and m.action == Marker.ADD]
            labels = [m for m in last.markers if m.type == Marker.TEXT_VIEW_FACING]
            rh.check(failures, {m.text for m in boxes} == ids,
                     f"a box per believed object {sorted(ids)}: {[m.text for m in boxes]}")
            rh.check(failures, all(m.header.frame_id == "world" for m in last.markers),
                     "markers in the world frame")
            rh.check(failures, all(m.header.stamp.to_sec() > t0 - 1 for m in last.markers),
                     "marker stamps are the frames' stamps")
            by_id = {o[0]: o for o in objects}
            rh.check(failures, all(abs(m.pose.position.x - by_id[m.text][1]) < 1e-6 and
                                   abs(m.pose.position.y - by_id[m.text][2]) < 1e-6
                                   for m in boxes if m.text in by_id),
                     "boxes at position/4")
            rh.check(failures, len(labels) == len(boxes) and all(
                re.match(r"^\S+ \S+ \d\.\d\d$", m.text) and m.text.split()[0] in ids
                for m in labels), f"labels 'id type confidence': {[m.text for m in labels]}")
            parsed = [json.loads(c) for c in changes]
            rh.check(failures, all({"step", "stamp", "added", "removed"} <= set(p) for p in parsed),
                     "changes are JSON with step, stamp, added, removed")
            rh.check(failures, any(a.startswith("on(") for p in parsed for a in p["added"]),
                     "an on/2 fact is among the added facts")
            steps = [p["step"] for p in parsed]
            rh.check(failures, steps == sorted(steps) and len(set(steps)) == len(steps),
                     "one change message per step, in order")
            late = []
            rospy.Subscriber("/scenekb/changes", String, lambda m: late.append(m.data))
            rh.check(failures, wait_for(lambda: late, 5), "/scenekb/changes is latched")
            d.process.send_signal(signal.SIGTERM)
            rc = d.process.wait(20)
            log = d.log()
        rh.check(failures, rc == 0, f"scenekbd stops cleanly on SIGTERM (exit {rc})")
        m = re.search(r"ros source: (\d+) color \+ (\d+) depth messages, (\d+) frames", log)
        rh.check(failures, m is not None and int(m.group(3)) > 0,
                 f"summary counts messages and frames: {m.group(0) if m else log[-800:]}")

        # 4. --facts with --ros: markers of objects that go are deleted.
        arrays_before = len(marker_arrays)
        facts = os.path.join(work, "goes.facts")
        with open(facts, "w") as out:
            for k in range(10):
                names = ["a", "b"] if k < 6 else ["a"]
                body = ", ".join(f"object({o}), type({o}, cube), color({o}, red), "
                                 f"size({o}, 0.05, 0.05, 0.05), position({o}, 0.{i}, 0.0, 0.025), "
                                 f"confidence({o}, 1.0)" for i, o in enumerate(names))
                out.write(f"step({k}.0, [{body}]).\n")
        with ScenekbDaemon(facts=facts, rate=2,
                           args=["--ros", "--ros-node-name", "scenekbd_replay"]) as d2:
            wait_for(lambda: "publishing /scenekb/objects" in d2.log(), 10)
            # --ros-node-name: the master knows the node by that name.
            state = xmlrpc.client.ServerProxy(f"http://127.0.0.1:{port}").getSystemState("/test")
            publishers = {topic: nodes for topic, nodes in state[2][0]}
            rh.check(failures, "/scenekbd_replay" in publishers.get("/scenekb/objects", []),
                     f"--ros-node-name names the node on the master: {publishers.get('/scenekb/objects')}")
            done = wait_for(lambda: any(mk.action == Marker.DELETE
                                        for a in marker_arrays[arrays_before:]
                                        for mk in a.markers), 20)
            rh.check(failures, done, "a believed object that goes is a DELETE marker (--facts)")
    finally:
        if master:
            master.stop()
        try:
            rospy.signal_shutdown("test done")
        except Exception:  # noqa: BLE001 - rospy not started when an early check failed
            pass
        remove_work_dir(work)
    print(f"test time {time.time() - t_start:.1f} s")
    report(failures)


if __name__ == "__main__":
    main()
