"""Shared by test_ros_*.py (issue 16): a real ROS 1 master on a free
loopback port, rendered frames as sensor_msgs, bag writing, truth checks.

    skip_without_ros()                      exit 77 unless scenekbd has ROS
    env = ros_env(work, port)               ROS_MASTER_URI, ROS_HOME, ROS_LOG_DIR, ROS_IP
    master = RosMaster(env).start()         rosmaster --core -p PORT; master.stop()
    frames, truth = rendered_frames(work)   blocks_stack.json via scenekb-render
    color_msg(f, stamp, "rgb8"), depth_msg(f, stamp, "16UC1"), info_msg(f, stamp), tf_msg(...)

Everything talks to 127.0.0.1 only; processes are stopped by pid; waits are
bounded.
"""
import json
import math
import os
import signal
import socket
import subprocess
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from scenekb_daemon import SOURCE_DIR, find_binary, find_scenekbd  # noqa: E402

SCENE = os.path.join(SOURCE_DIR, "examples/scenes/blocks_stack.json")
CAMERA_FRAME = "camera_rgb_optical_frame"


def skip_without_ros():
    """Exit 77 (ctest: skipped) when this build has no ROS (SCENEKB_ROS off)
    or the Python ROS packages are missing."""
    flag = os.environ.get("SCENEKB_ROS")
    if flag is not None and flag.upper() in ("OFF", "0", "FALSE", "NO", ""):
        print("SKIP: built with SCENEKB_ROS=OFF (no ROS 1 packages found at configure time)")
        sys.exit(77)
    try:
        out = subprocess.run([find_scenekbd(), "--help"], capture_output=True, text=True,
                             timeout=30).stdout
    except (OSError, FileNotFoundError, subprocess.TimeoutExpired) as e:
        print(f"SKIP: cannot run scenekbd: {e}")
        sys.exit(77)
    if "--ros-topics" not in out:
        print("SKIP: this scenekbd was built without ROS (SCENEKB_ROS=OFF)")
        sys.exit(77)
    try:
        import rosbag  # noqa: F401
        import rospy  # noqa: F401
    except ImportError as e:
        print(f"SKIP: python3-rospy / python3-rosbag missing: {e}")
        sys.exit(77)


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def ros_env(work, port):
    """The environment of every ROS process of a test: its own master on
    127.0.0.1:port, logs in the test's folder, loopback only."""
    home = os.path.join(work, "ros_home")
    os.makedirs(home, exist_ok=True)
    env = {"ROS_MASTER_URI": f"http://127.0.0.1:{port}", "ROS_HOME": home,
           "ROS_LOG_DIR": os.path.join(home, "log"), "ROS_IP": "127.0.0.1"}
    return env


def apply_env(env):
    os.environ.update(env)
    os.environ.pop("ROS_HOSTNAME", None)


class RosMaster:
    """rosmaster --core on the port of env's ROS_MASTER_URI."""

    def __init__(self, env, work):
        self.env = dict(os.environ, **env)
        self.port = int(env["ROS_MASTER_URI"].rsplit(":", 1)[1])
        self.log_path = os.path.join(work, f"rosmaster_{self.port}.log")
        self.process = None

    def start(self, timeout=20.0):
        self._log = open(self.log_path, "wb")
        self.process = subprocess.Popen(["rosmaster", "--core", "-p", str(self.port)],
                                        env=self.env, stdout=self._log, stderr=subprocess.STDOUT)
        deadline = time.time() + timeout
        import xmlrpc.client
        while time.time() < deadline:
            if self.process.poll() is not None:
                raise RuntimeError(f"rosmaster exited with {self.process.returncode}")
            try:
                code, _, _ = xmlrpc.client.ServerProxy(
                    f"http://127.0.0.1:{self.port}").getPid("/test")
                if code == 1:
                    return self
            except OSError:
                pass
            time.sleep(0.1)
        self.stop()
        raise RuntimeError(f"rosmaster did not answer on port {self.port} in {timeout} s")

    def stop(self):
        if self.process is not None and self.process.poll() is None:
            self.process.send_signal(signal.SIGINT)
            try:
                self.process.wait(10)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()
        if self.process is not None:
            self._log.close()
        self.process = None


def rendered_frames(work):
    """blocks_stack.json rendered (8 frames) and read back as raw pixels:
    ([{color: HxWx3 BGR uint8, depth: HxW float32 metres, fx.., pose 4x4}], truth)."""
    import numpy as np
    tum = os.path.join(work, "render")
    subprocess.run([find_binary("perception/scenekb-render"), SCENE, tum], check=True,
                   stdout=subprocess.DEVNULL)
    raw = os.path.join(work, "raw")
    subprocess.run([find_binary("tests/scenekb_test_raw_frames"), f"tum:{tum}", raw], check=True,
                   stdout=subprocess.DEVNULL)
    with open(os.path.join(raw, "index.json")) as f:
        index = json.load(f)
    frames = []
    for e in index:
        w, h = e["width"], e["height"]
        e["color"] = np.fromfile(os.path.join(raw, e["color"]), dtype=np.uint8).reshape(h, w, 3)
        e["depth"] = np.fromfile(os.path.join(raw, e["depth"]), dtype=np.float32).reshape(h, w)
        e["pose"] = np.array(e["world_T_camera"], dtype=float).reshape(4, 4)
        frames.append(e)
    with open(os.path.join(tum, "truth.json")) as f:
        truth = json.load(f)
    return frames, truth


def _header(stamp, frame_id):
    from std_msgs.msg import Header
    return Header(stamp=stamp, frame_id=frame_id)


def color_msg(f, stamp, encoding="rgb8", frame_id=CAMERA_FRAME):
    from sensor_msgs.msg import Image
    bgr = f["color"]
    h, w = bgr.shape[:2]
    if encoding == "rgb8":
        data, step = bgr[:, :, ::-1].tobytes(), 3 * w
    elif encoding == "bgr8":
        data, step = bgr.tobytes(), 3 * w
    else:  # an encoding scenekbd does not take: the bytes do not matter
        data, step = bytes(2 * w * h), 2 * w
    return Image(header=_header(stamp, frame_id), height=h, width=w, encoding=encoding,
                 is_bigendian=0, step=step, data=data)


def depth_msg(f, stamp, encoding="16UC1", frame_id=CAMERA_FRAME):
    """16UC1 millimetres (0 = none) or 32FC1 metres (NaN = none)."""
    import numpy as np
    from sensor_msgs.msg import Image
    d = f["depth"]
    h, w = d.shape
    if encoding == "16UC1":
        mm = np.where(np.isfinite(d), np.round(d * 1000.0), 0).astype("<u2")
        data, step = mm.tobytes(), 2 * w
    else:
        data, step = d.astype("<f4").tobytes(), 4 * w
    return Image(header=_header(stamp, frame_id), height=h, width=w, encoding=encoding,
                 is_bigendian=0, step=step, data=data)


def info_msg(f, stamp, frame_id=CAMERA_FRAME):
    from sensor_msgs.msg import CameraInfo
    k = [f["fx"], 0.0, f["cx"], 0.0, f["fy"], f["cy"], 0.0, 0.0, 1.0]
    p = [f["fx"], 0.0, f["cx"], 0.0, 0.0, f["fy"], f["cy"], 0.0, 0.0, 0.0, 1.0, 0.0]
    return CameraInfo(header=_header(stamp, frame_id), height=f["height"], width=f["width"],
                      distortion_model="plumb_bob", D=[0.0] * 5, K=k, P=p,
                      R=[1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0])


def _quaternion(r):
    """(x, y, z, w) of a rotation matrix."""
    t = r[0][0] + r[1][1] + r[2][2]
    if t > 0:
        s = math.sqrt(t + 1.0) * 2
        return ((r[2][1] - r[1][2]) / s, (r[0][2] - r[2][0]) / s, (r[1][0] - r[0][1]) / s, s / 4)
    i = max(range(3), key=lambda k: r[k][k])
    j, k = (i + 1) % 3, (i + 2) % 3
    s = math.sqrt(1.0 + r[i][i] - r[j][j] - r[k][k]) * 2
    q = [0.0, 0.0, 0.0]
    q[i] = s / 4
    q[j] = (r[j][i] + r[i][j]) / s
    q[k] = (r[k][i] + r[i][k]) / s
    return q[0], q[1], q[2], (r[k][j] - r[j][k]) / s


def tf_msg(f, stamp, parent="world", child=CAMERA_FRAME):
    """tf2_msgs/TFMessage: parent -> child = the frame's world_T_camera."""
    from geometry_msgs.msg import TransformStamped
    from tf2_msgs.msg import TFMessage
    m = f["pose"]
    t = TransformStamped(header=_header(stamp, parent), child_frame_id=child)
    t.transform.translation.x, t.transform.translation.y, t.transform.translation.z = m[:3, 3]
    q = _quaternion(m[:3, :3].tolist())
    t.transform.rotation.x, t.transform.rotation.y, t.transform.rotation.z, \
        t.transform.rotation.w = q
    return TFMessage(transforms=[t])


def beliefs(kb):
    """(objects [(id, x, y, z)], on pairs [(a, b)]) believed now."""
    objs = kb.query("findall(O-[X,Y,Z], (object(O), position(O, X, Y, Z)), L)")[0]["L"]
    ons = kb.query("findall(A-B, on(A, B), L)")[0]["L"]
    return ([(o["args"][0], *o["args"][1]) for o in objs],
            [(p["args"][0], p["args"][1]) for p in ons])


def match_truth(objects, ons, truth, tolerance=0.03):
    """Failures (list of text) comparing believed objects and on/2 with the
    renderer's truth: every truth object has one believed object within
    `tolerance` of its centre (world frame, metres), and on/2 is the truth's
    pairs."""
    failures = []
    by_truth = {}
    for t in truth["objects"]:
        tx, ty, tz = t["position"]
        near = [o for o in objects
                if math.sqrt((o[1] - tx) ** 2 + (o[2] - ty) ** 2 + (o[3] - tz) ** 2) <= tolerance]
        if len(near) != 1:
            failures.append(f"truth object {t['id']} at ({tx:.3f}, {ty:.3f}, {tz:.3f}): believed "
                            f"{len(near)} within {tolerance} m ({objects})")
        else:
            by_truth[t["id"]] = near[0][0]
    if len(objects) != len(truth["objects"]):
        failures.append(f"{len(objects)} objects believed, truth has {len(truth['objects'])}")
    want = sorted((by_truth.get(a, "?" + a), by_truth.get(b, "?" + b))
                  for a, b in truth["relations"]["on"])
    if sorted(ons) != want:
        failures.append(f"on/2 {sorted(ons)}, truth {want}")
    return failures


def check(failures, cond, what):
    print(("ok   " if cond else "FAIL ") + what)
    if not cond:
        failures.append(what)
    return cond
