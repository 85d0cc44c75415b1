#!/usr/bin/python3
"""The bags `render --bag` and `bag` write, read back by the reference readers and replayed.

1. Renders three frames of the surgical sequence (small sensor, sequence.fps 30) with
   `render --bag W/seq.mcap`, and `bag` writes the same folder as W/seq.bag (ROS 1) and again
   as MCAP, which must be byte-equal to what `render --bag` wrote; so must the bag of a render
   resumed after a lost frame.
2. Foxglove's TypeScript MCAP reader and ROS 2 deserialiser (read_mcap.cjs, installed by
   ci/install-deps under tests/bag/node_modules) read the MCAP: profile, schemas, topics, counts,
   stamps, frame ids, and every field against the render folder: images and labels byte-equal
   to the PNGs, disparities to the TIFF, depths and the cloud to the folder's mm / 1000,
   camera_info's K and D to cameras.json, the truth on /tf to poses.json.
3. Broken bags (truncated, a flipped byte, empty, garbage) and wrong topics: one line, exit 2,
   nothing written (mismatched stamps: tests/test_bag.cpp).
4. `reconstruct --bag` on both bags (calibration from camera_info) gives, for every frame, the
   same cloud.ply, byte for byte, as `reconstruct --left --right` on the folder's PNGs with the
   calibration it wrote; that calibration's R and T are cameras.json's right_from_left.

Usage: check_bag.py MSCS_TWIN SOURCE_DIR WORK_DIR
"""
import filecmp
import json
import os
import shutil
import subprocess
import sys

import cv2
import numpy as np

EPOCH_NS = 1704067200 * 10**9
FPS = 30.0
FRAMES = 3
TOPICS = {  # topic: (schema, frame_id)
    "/stereo/left/image_raw": ("sensor_msgs/msg/Image", "mscs_left_optical"),
    "/stereo/right/image_raw": ("sensor_msgs/msg/Image", "mscs_right_optical"),
    "/stereo/left/camera_info": ("sensor_msgs/msg/CameraInfo", "mscs_left_optical"),
    "/stereo/right/camera_info": ("sensor_msgs/msg/CameraInfo", "mscs_right_optical"),
    "/tf": ("tf2_msgs/msg/TFMessage", None),
    "/truth/left/depth": ("sensor_msgs/msg/Image", "mscs_left_optical"),
    "/truth/right/depth": ("sensor_msgs/msg/Image", "mscs_right_optical"),
    "/truth/left/labels": ("sensor_msgs/msg/Image", "mscs_left_optical"),
    "/truth/right/labels": ("sensor_msgs/msg/Image", "mscs_right_optical"),
    "/truth/left/disparity": ("sensor_msgs/msg/Image", "mscs_left_optical"),
    "/truth/left/cloud": ("sensor_msgs/msg/PointCloud2", "mscs_left_optical"),
}
FAILURES = []


def check(ok, what):
    if not ok:
        FAILURES.append(what)
        print("FAIL " + what, flush=True)


def run(cmd, **kw):
    p = subprocess.run(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw)
    if p.returncode != 0:
        sys.exit("command failed (%d): %s\n%s%s" % (p.returncode, " ".join(cmd), p.stdout, p.stderr))
    return p


def read_ply(path):
    """Our binary little-endian PLY: x y z float, red green blue uchar, label uchar."""
    with open(path, "rb") as f:
        data = f.read()
    end = data.index(b"end_header\n") + len(b"end_header\n")
    header = data[:end].decode().splitlines()
    n = int(next(l for l in header if l.startswith("element vertex")).split()[2])
    props = [l.split()[2] for l in header if l.startswith("property")]
    types = {"x": "<f4", "y": "<f4", "z": "<f4", "red": "u1", "green": "u1", "blue": "u1",
             "label": "u1"}
    return np.frombuffer(data[end:], dtype=[(p, types[p]) for p in props], count=n)


def quat_matrix(q):
    x, y, z, w = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def check_mcap(index, js, seq):
    check(index["header"]["profile"] == "ros2", "profile ros2: %s" % index["header"])
    schemas = {s["id"]: s for s in index["schemas"]}
    check(all(s["encoding"] == "ros2msg" for s in schemas.values()), "schemas are ros2msg")
    channels = {c["topic"]: c for c in index["channels"]}
    check(set(channels) == set(TOPICS) | {"/tf_static"}, "topics: %s" % sorted(channels))
    for topic, c in channels.items():
        want = TOPICS.get(topic, ("tf2_msgs/msg/TFMessage", None))[0]
        check(schemas[c["schemaId"]]["name"] == want, "%s's schema is %s" % (topic, want))
        check(c["messageEncoding"] == "cdr", "%s is CDR" % topic)
    total = FRAMES * len(TOPICS) + 1
    check(len(index["messages"]) == total, "%d messages, %d read" % (total, len(index["messages"])))
    check(index["statistics"]["messageCount"] == str(total), "statistics count")
    check(index["chunkIndexes"] >= 1 and index["opcodes"].get("MessageIndex", 0) >= 1,
          "chunk and message indexes")
    counts = {}
    for m in index["messages"]:
        counts[m["topic"]] = counts.get(m["topic"], 0) + 1
    check(all(counts.get(t) == FRAMES for t in TOPICS) and counts.get("/tf_static") == 1,
          "per-topic counts %s" % counts)

    seen = {}
    for m in index["messages"]:
        topic = m["topic"]
        i = seen.get(topic, 0)
        seen[topic] = i + 1
        stamp = EPOCH_NS + round(i * 1e9 / FPS)
        frame = os.path.join(seq, "frame_%04d" % i)
        check(int(m["logTime"]) == stamp, "%s #%d log time %s, want %d" % (topic, i, m["logTime"], stamp))
        header = m.get("header") or m["transforms"][0]["header"]
        got = header["stamp"]["sec"] * 10**9 + header["stamp"]["nanosec"]
        check(got == stamp, "%s #%d header stamp %d, want %d" % (topic, i, got, stamp))
        fid = TOPICS.get(topic, (None, None))[1]
        if fid:
            check(header["frame_id"] == fid, "%s frame_id %s" % (topic, header["frame_id"]))
        cams = json.load(open(os.path.join(frame, "cameras.json")))

        def blob(key="data"):
            return open(os.path.join(js, m[key]["bin"]), "rb").read()

        if topic.endswith("image_raw"):
            side = topic.split("/")[2]
            want = cv2.imread(os.path.join(frame, side + ".png"), cv2.IMREAD_UNCHANGED)[:, :, ::-1]
            check(m["encoding"] == "rgb8" and m["step"] == want.shape[1] * 3, "%s rgb8" % topic)
            check(blob() == np.ascontiguousarray(want).tobytes(),
                  "%s #%d equals %s.png byte for byte" % (topic, i, side))
        elif topic.endswith("labels"):
            side = topic.split("/")[2]
            want = cv2.imread(os.path.join(frame, "labels_%s.png" % side), cv2.IMREAD_UNCHANGED)
            check(m["encoding"] == "mono8" and blob() == want.tobytes(),
                  "%s #%d equals labels_%s.png" % (topic, i, side))
        elif topic.endswith("depth"):
            side = topic.split("/")[2]
            want = cv2.imread(os.path.join(frame, "depth_%s.tiff" % side), cv2.IMREAD_UNCHANGED)
            got = np.frombuffer(blob(), "<f4").reshape(want.shape)
            same_nan = np.array_equal(np.isnan(got), np.isnan(want))
            ok = np.isfinite(want)
            check(m["encoding"] == "32FC1" and same_nan and
                  np.allclose(got[ok], want[ok] / 1000.0, rtol=1e-6, atol=0),
                  "%s #%d is depth_%s.tiff in metres" % (topic, i, side))
        elif topic.endswith("disparity"):
            want = cv2.imread(os.path.join(frame, "disparity_left.tiff"), cv2.IMREAD_UNCHANGED)
            check(blob() == want.astype("<f4").tobytes(), "%s #%d equals the TIFF" % (topic, i))
        elif topic.endswith("camera_info"):
            side = topic.split("/")[2]
            c = cams[side]
            check(m["k"] == [v for row in c["K"] for v in row] and m["d"] == c["dist"] and
                  m["distortion_model"] == "plumb_bob" and m["width"] == c["width"],
                  "%s #%d K, D from cameras.json" % (topic, i))
            p = np.array(m["p"]).reshape(3, 4)
            check(p[0, 3] == 0 if side == "left" else p[0, 3] < 0, "%s P's baseline" % topic)
        elif topic == "/tf":
            poses = json.load(open(os.path.join(frame, "poses.json")))
            want = {"truth/" + k[len("cam_left_from_"):]: np.array(v)
                    for k, v in poses.items() if k.startswith("cam_left_from_")}
            got = {t["child_frame_id"]: t for t in m["transforms"]}
            check(set(got) == set(want), "/tf children %s" % sorted(got))
            for name, t in got.items():
                tr, q = t["transform"]["translation"], t["transform"]["rotation"]
                check(t["header"]["frame_id"] == "mscs_left_optical", "/tf parent")
                check(np.allclose([tr["x"], tr["y"], tr["z"]], want[name][:3, 3] / 1000, atol=1e-12) and
                      np.allclose(quat_matrix([q["x"], q["y"], q["z"], q["w"]]), want[name][:3, :3],
                                  atol=1e-9), "/tf %s #%d is poses.json's" % (name, i))
        elif topic == "/tf_static":
            rig = np.array(cams["left_from_rig"])
            t = {x["child_frame_id"]: x for x in m["transforms"]}["mscs_left_optical"]
            tr = t["transform"]["translation"]
            rig_from_left = np.linalg.inv(rig)
            check(t["header"]["frame_id"] == "mscs_rig" and
                  np.allclose([tr["x"], tr["y"], tr["z"]], rig_from_left[:3, 3] / 1000, atol=1e-12),
                  "/tf_static rig -> left")
        elif topic.endswith("cloud"):
            ply = read_ply(os.path.join(frame, "gt_cloud_left.ply"))
            pts = np.frombuffer(blob(), dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"),
                                               ("rgb", "<u4"), ("label", "u1"), ("pad", "V3")])
            check(m["width"] * m["height"] == len(ply) == len(pts) and m["point_step"] == 20,
                  "%s #%d has the PLY's %d points" % (topic, i, len(ply)))
            names = [f["name"] for f in m["fields"]]
            check(names == ["x", "y", "z", "rgb", "label"], "cloud fields %s" % names)
            rgb = (ply["red"].astype(np.uint32) << 16) | (ply["green"].astype(np.uint32) << 8) | ply["blue"]
            check(np.array_equal(pts["label"], ply["label"]) and np.array_equal(pts["rgb"], rgb),
                  "%s #%d labels and colours" % (topic, i))
            for a in "xyz":
                check(np.allclose(pts[a], ply[a] / np.float32(1000), rtol=1e-6, atol=0, equal_nan=True),
                      "%s #%d %s in metres" % (topic, i, a))


def check_hostile(exe, work):
    """Broken bags and wrong requests: one line on stderr, exit 2, nothing written."""
    mcap = open(os.path.join(work, "seq.mcap"), "rb").read()
    ros1 = open(os.path.join(work, "seq.bag"), "rb").read()
    bad = os.path.join(work, "bad")
    os.makedirs(bad)
    files = {
        "truncated.mcap": mcap[: len(mcap) // 2],
        "flipped.mcap": mcap[:5000] + bytes([mcap[5000] ^ 0xFF]) + mcap[5001:],
        "empty.mcap": b"",
        "truncated.bag": ros1[: len(ros1) // 2],
        "garbage.bag": b"#ROSBAG V2.0\n" + bytes(range(256)) * 40,
    }
    for name, data in files.items():
        open(os.path.join(bad, name), "wb").write(data)
    seq_mcap = os.path.join(work, "seq.mcap")
    cases = [([f], "") for f in files] + [
        (["seq.mcap", "--left-topic", "/nope"], "has no topic '/nope'"),
        (["seq.mcap", "--left-topic", "/truth/left/cloud"], "not sensor_msgs/Image"),
        (["seq.mcap", "--right-topic", "/truth/left/depth"], "32FC1"),
        (["seq.mcap", "--left-topic", "/truth/left/labels", "--right-topic",
          "/truth/right/labels"], "has no /truth/left/camera_info"),
    ]
    for args, want in cases:
        path = os.path.join(bad, args[0]) if args[0] in files else seq_mcap
        out = os.path.join(bad, "out_" + args[0])
        p = subprocess.run([exe, "reconstruct", "--bag", path] + args[1:] + ["--out", out],
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        lines = p.stderr.strip().splitlines()
        check(p.returncode == 2 and len(lines) == 1 and want in p.stderr and
              not os.path.exists(out) and "internal error" not in p.stderr,
              "reconstruct --bag %s: exit %d, %r" % (" ".join(args), p.returncode, p.stderr))


def main():
    exe, src, work = sys.argv[1:4]
    exe = os.path.abspath(exe)
    shutil.rmtree(work, ignore_errors=True)
    os.makedirs(work)
    seq = os.path.join(work, "seq")
    run([exe, "render", os.path.join(src, "scenes/skull_sequence.yaml"), "--out", seq,
         "--frames", str(FRAMES), "--set", "rig.sensor.width_px=640", "--set",
         "rig.sensor.height_px=360", "--set", "sequence.fps=30", "--bag",
         os.path.join(work, "seq.mcap")])
    run([exe, "bag", seq, "--out", os.path.join(work, "seq.bag")])
    # The folder read back gives the very bytes `render --bag` wrote from the frames in memory.
    run([exe, "bag", seq, "--out", os.path.join(work, "again.mcap")])
    check(filecmp.cmp(os.path.join(work, "seq.mcap"), os.path.join(work, "again.mcap"),
                      shallow=False), "render --bag and bag of its folder write the same bytes")
    # An interrupted render resumed with --bag: the kept frames come from their folders, and the
    # bag is the uninterrupted one.
    shutil.rmtree(os.path.join(seq, "frame_0001"))
    run([exe, "render", os.path.join(src, "scenes/skull_sequence.yaml"), "--out", seq,
         "--frames", str(FRAMES), "--set", "rig.sensor.width_px=640", "--set",
         "rig.sensor.height_px=360", "--set", "sequence.fps=30", "--resume", "--bag",
         os.path.join(work, "resumed.mcap")])
    check(filecmp.cmp(os.path.join(work, "seq.mcap"), os.path.join(work, "resumed.mcap"),
                      shallow=False), "render --resume --bag writes the uninterrupted bag")

    node_modules = os.path.join(src, "tests/bag/node_modules")
    if not os.path.isdir(os.path.join(node_modules, "@mcap/core")):
        sys.exit("the reference readers are not installed (ci/install-deps: npm ci in tests/bag)")
    js = os.path.join(work, "js")
    run(["node", os.path.join(src, "tests/bag/read_mcap.cjs"), os.path.join(work, "seq.mcap"), js],
        env=dict(os.environ, NODE_PATH=node_modules))
    check_mcap(json.load(open(os.path.join(js, "index.json"))), js, seq)

    for name in ("seq.mcap", "seq.bag"):
        out = os.path.join(work, "from_" + name.replace(".", "_"))
        run([exe, "reconstruct", "--bag", os.path.join(work, name), "--out", out])
        calib = os.path.join(out, "calib_from_camera_info.yaml")
        fs = cv2.FileStorage(calib, cv2.FILE_STORAGE_READ)
        cams = json.load(open(os.path.join(seq, "frame_0000/cameras.json")))
        rl = np.array(cams["right_from_left"])
        check(np.allclose(fs.getNode("R").mat(), rl[:3, :3], atol=1e-9) and
              np.allclose(fs.getNode("T").mat().ravel(), rl[:3, 3], atol=1e-6),
              "%s: the camera_info calibration's R, T are right_from_left" % name)
        for i in range(FRAMES):
            frame = os.path.join(seq, "frame_%04d" % i)
            ref = os.path.join(work, "folder_%s_%d" % (name, i))
            run([exe, "reconstruct", "--left", os.path.join(frame, "left.png"), "--right",
                 os.path.join(frame, "right.png"), "--calib", calib, "--out", ref])
            check(filecmp.cmp(os.path.join(out, "frame_%04d/cloud.ply" % i),
                              os.path.join(ref, "cloud.ply"), shallow=False),
                  "%s frame %d: reconstruct --bag's cloud is the folder's, byte for byte" % (name, i))
    check_hostile(exe, work)
    if FAILURES:
        sys.exit("%d checks failed" % len(FAILURES))
    print("bags: %d messages read back by the reference MCAP reader, all equal to the folder; "
          "reconstruct --bag equals the folder for %d frames of both formats" %
          (FRAMES * len(TOPICS) + 1, FRAMES))


if __name__ == "__main__":
    main()
