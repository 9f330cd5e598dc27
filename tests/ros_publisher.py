"""The "robot" of the live tests: a separate process that publishes ROS 2 topics over DDS
with ROS 2's names, types and QoS, and writes the very same messages into a bag.

    python tests/ros_publisher.py OUT.mcap --frames 30 [--rate 30] [--wait 2]

Publishes, in time order: ``/camera/image_raw`` (sensor_msgs/Image, mono8 640×480: Debian's
ViSP Castle-simu frames where installed, else generated ones) at 30 Hz of message time,
``/joint_states`` (JointState, 2 joints) at 90 Hz, ``/odom`` (Odometry) at 30 Hz and
``/tf`` (odom → base_link) at 30 Hz. Header stamps are message time (T0 + offsets), so the
snapshots depend on the data only, not on when they arrived. The robot stands still after
the first two thirds (for the idle detection). Prints ``ready`` once its writers exist,
waits ``--wait`` seconds for subscribers to match, publishes paced by ``--rate`` × real
time (0: as fast as reliable delivery allows), prints ``done N`` and lingers ``--linger``
seconds so reliable samples are delivered before the process leaves.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from robolethe.io import convert as C
from robolethe.io import types as T
from robolethe.io.writer import BagWriter
from robolethe.ros import dds

T0 = 1_766_000_000_000_000_000
CASTLE = Path("/usr/share/visp-images-data/ViSP-images/mbt-depth/Castle-simu/Images")


def frames(n: int) -> list[np.ndarray]:
    import cv2

    out = []
    for i in range(n):
        path = CASTLE / f"Image_{i % 150 + 1:04d}.pgm"
        img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED) if path.is_file() else None
        if img is None:
            rng = np.random.default_rng(i // 3)  # generated: changes every third frame
            img = rng.integers(0, 255, (480, 640), dtype=np.uint8)
        out.append(img)
    return out


def messages(store: object, n_frames: int) -> list[tuple[int, str, str, object]]:
    """(time ns, topic, type, message) in time order."""
    out: list[tuple[int, str, str, object]] = []
    imgs = frames(n_frames)
    period = 1_000_000_000 // 30
    still_after = 2 * n_frames // 3
    for i in range(n_frames):
        t = T0 + i * period
        k = min(i, still_after)
        pose = {"pose": np.array([0.05 * k, 0.02 * k, 0.01 * k])}
        out.append((t, "/camera/image_raw", T.IMAGE,
                    C.image_msg(store, t, "camera", imgs[i], "mono8")))
        out.append((t + 1, "/odom", T.ODOMETRY,
                    C.odometry_msg(store, t + 1, "odom", "base_link", pose)))
        out.append((t + 2, "/tf", T.TF_MESSAGE,
                    C.tf_msg(store, t + 2, "odom", "base_link", pose)))
        for j in range(3):
            tj = t + 3 + j * (period // 3)
            q = np.array([0.1 * min(3 * i + j, 3 * still_after), -0.05 * k])
            out.append((tj, "/joint_states", T.JOINT_STATE,
                        C.joint_state_msg(store, tj, ["arm_1", "arm_2"], {"positions": q})))
    out.sort(key=lambda m: m[0])
    return out


def main(argv: list[str]) -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("bag")
    ap.add_argument("--frames", type=int, default=30)
    ap.add_argument("--rate", type=float, default=1.0)
    ap.add_argument("--wait", type=float, default=2.0)
    ap.add_argument("--linger", type=float, default=2.0)
    ap.add_argument("--best-effort", action="store_true")
    args = ap.parse_args(argv)

    store = T.ros2_typestore()
    msgs = messages(store, args.frames)
    participant = dds.participant()
    topics = sorted({(m[1], m[2]) for m in msgs})
    writers = {}
    for topic, msgtype in topics:
        writers[topic] = dds.open_writer(participant, topic, msgtype,
                                         reliable=not args.best_effort, depth=len(msgs) + 10,
                                         typestore=store)
    with BagWriter(args.bag) as bag:
        conns = {topic: bag.add_topic(topic, msgtype) for topic, msgtype in topics}
        print("ready", flush=True)
        time.sleep(args.wait)
        start = time.monotonic()
        for t, topic, msgtype, msg in msgs:
            if args.rate > 0:
                due = start + (t - T0) / 1e9 / args.rate
                wait = due - time.monotonic()
                if wait > 0:
                    time.sleep(wait)
            cdr = store.serialize_cdr(msg, msgtype)
            bag.write(conns[topic], t, cdr)
            dds.write_cdr(writers[topic], cdr, t)
    print(f"done {len(msgs)}", flush=True)
    time.sleep(args.linger)


if __name__ == "__main__":
    main(sys.argv[1:])
