"""The Python package against the C++ bench: the same bytes as `mscs-twin render`, errors as
exceptions, lifetimes, the GIL released while rendering. Run by ctest (python_package) with
PYTHONPATH=<build>/python and MSCS_TWIN_CLI=<build>/validation/mscs-twin."""
import gc
import os
import pathlib
import subprocess
import threading
import time

import cv2
import numpy as np
import pytest

import mscs_twin

CLI = os.environ.get("MSCS_TWIN_CLI", "mscs-twin")
SMALL = {"rig.sensor.binning": 8}  # 240 x 135: quick
SMALL_SET = ["--set", "rig.sensor.binning=8"]


def rss_mb():
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    return 0.0


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    """Frame 0 of the default scene at 240 x 135, as `mscs-twin render` writes it."""
    out = tmp_path_factory.mktemp("render")
    subprocess.run([CLI, "render", "--out", str(out / "r"), *SMALL_SET], check=True,
                   stdout=subprocess.DEVNULL)
    dirs = sorted(p for p in (out / "r").iterdir() if p.name.startswith("frame_"))
    return dirs[0]


def read(path, flags=cv2.IMREAD_UNCHANGED):
    image = cv2.imread(str(path), flags)
    assert image is not None, path
    return image


def test_a_frame_is_the_bytes_render_writes(rendered):
    f = mscs_twin.Bench.default(set=SMALL).render(0)
    assert f.left.shape == (135, 240, 3) and f.left.dtype == np.uint8
    # The files are BGR (OpenCV); the arrays RGB.
    assert np.array_equal(f.left, read(rendered / "left.png")[:, :, ::-1])
    assert np.array_equal(f.right, read(rendered / "right.png")[:, :, ::-1])
    assert np.array_equal(f.labels_left, read(rendered / "labels_left.png"))
    assert np.array_equal(f.labels_right, read(rendered / "labels_right.png"))
    for name, array in [("depth_left", f.depth_left), ("depth_right", f.depth_right),
                        ("disparity_left", f.disparity), ("vparallax_left", f.vparallax),
                        ("normals_left", f.normals)]:
        expected = read(rendered / f"{name}.tiff")
        if expected.ndim == 3:
            expected = expected[:, :, ::-1]  # cv2 reads 3 channels as BGR: the file is (x, y, z)
        assert array.dtype == np.float32 and array.shape == expected.shape, name
        # Bit for bit, NaN where nothing was hit included.
        assert np.array_equal(array.view(np.uint32), expected.view(np.uint32)), name


def test_a_frames_arrays_are_read_only_views():
    f = mscs_twin.Bench.default(set=SMALL).render(0)
    for a in (f.left, f.disparity, f.depth_left, f.normals, f.labels_left):
        assert not a.flags.writeable
    with pytest.raises(ValueError):
        f.disparity[0, 0] = 1  # the truth the scores use
    # A copy is the user's: the score still compares with the render.
    estimate = f.disparity.copy()
    estimate += 0.25
    assert mscs_twin.score.disparity(f, estimate)["median_abs"] == pytest.approx(0.25, abs=1e-6)


def test_cameras_and_poses_are_the_files(rendered):
    import json
    f = mscs_twin.Bench.default(set=SMALL).render(0)
    poses = json.loads((rendered / "poses.json").read_text())
    assert set(f.poses) == {k[len("cam_left_from_"):] for k in poses if k.startswith("cam_left_")}
    for name, m in f.poses.items():
        assert m.shape == (4, 4)
        np.testing.assert_array_equal(m, np.array(poses["cam_left_from_" + name]))
    left = f.cameras["left"]
    assert left["size"] == (240, 135)
    assert left["K"].shape == (3, 3) and left["dist"].shape == (5,)
    r = f.cameras["right_from_left"]
    np.testing.assert_allclose(r[:3, :3] @ r[:3, :3].T, np.eye(3), atol=1e-12)


def test_len_is_the_scenes_frames():
    assert len(mscs_twin.Bench.default(set=SMALL)) == 1
    assert len(mscs_twin.Bench.skull_sequence(set=SMALL)) == 105


def test_bad_input_is_an_input_error_with_one_line():
    scenes = pathlib.Path(__file__).parents[3] / "scenes"
    text = (scenes / "default.yaml").read_text()
    assert len(mscs_twin.Bench.from_yaml(text, set=SMALL)) == 1
    with pytest.raises(mscs_twin.InputError) as e:
        mscs_twin.Bench.from_yaml(text + "\nno_such_key: 1\n")
    assert "no_such_key" in str(e.value) and "\n" not in str(e.value)
    assert len(mscs_twin.Bench.from_file(str(scenes / "default.yaml"), set=SMALL)) == 1
    assert issubclass(mscs_twin.InputError, ValueError)
    with pytest.raises(mscs_twin.InputError, match="rig.sensor.nonsense"):
        mscs_twin.Bench.default(set={"rig.sensor.nonsense": 3})
    with pytest.raises(mscs_twin.InputError):
        mscs_twin.Bench.from_file("/no/such/scene.yaml")
    bench = mscs_twin.Bench.default(set=SMALL)
    with pytest.raises(mscs_twin.InputError, match="frame 1"):
        bench.render(1)
    with pytest.raises(mscs_twin.InputError):
        mscs_twin.Bench.default(set=["rig.sensor.binning=8"])  # a dict, not a list


def test_a_frame_outlives_its_bench():
    bench = mscs_twin.Bench.default(set=SMALL)
    f = bench.render(0)
    expected = f.left.copy()
    del bench
    gc.collect()
    assert np.array_equal(f.left, expected)
    left = f.left
    del f
    gc.collect()
    assert np.array_equal(left, expected)  # the array keeps its buffer


def test_no_leak_over_200_renders():
    bench = mscs_twin.Bench.default(set=SMALL)
    for _ in range(20):
        bench.render(0)
    gc.collect()
    before = rss_mb()
    for _ in range(200):
        f = bench.render(0)
        del f
    gc.collect()
    grown = rss_mb() - before
    # A frame at 240 x 135 holds about 1.3 MB; 200 leaked frames would be 260 MB.
    assert grown < 20, f"RSS grew {grown:.1f} MB over 200 renders"


def test_python_runs_while_another_thread_renders():
    bench = mscs_twin.Bench.default()  # 960 x 540: long enough to see
    done = threading.Event()
    span = {}

    def render():
        span["start"] = time.perf_counter()
        bench.render(0)
        span["end"] = time.perf_counter()
        done.set()

    ticks = []
    t = threading.Thread(target=render)
    t.start()
    while not done.is_set():
        ticks.append(time.perf_counter())
    t.join()
    during = [x for x in ticks if span["start"] < x < span["end"]]
    # With the GIL held for the whole render this thread would not run until it returned.
    assert span["end"] - span["start"] > 0.02
    assert len(during) > 1000, f"{len(during)} ticks in {span['end'] - span['start']:.3f} s"


def test_two_threads_render_the_same_bytes():
    bench = mscs_twin.Bench.default(set=SMALL)
    expected = bench.render(0).left
    results = [None, None]

    def work(k):
        results[k] = bench.render(0).left

    threads = [threading.Thread(target=work, args=(k,)) for k in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert all(np.array_equal(r, expected) for r in results)


def test_scores_are_the_clis_to_the_last_digit(rendered, tmp_path):
    import json
    f = mscs_twin.Bench.default(set=SMALL).render(0)
    # An estimate with errors and holes: the truth, shifted, noisy, a band missing.
    rng = np.random.default_rng(7)
    disparity = f.disparity + 0.3 + rng.normal(0, 0.4, f.disparity.shape).astype(np.float32)
    disparity[:, :20] = np.nan
    depth = f.depth_left + rng.normal(0, 0.05, f.depth_left.shape).astype(np.float32)
    for kind, estimate, ours in [
            ("disparity", disparity, mscs_twin.score.disparity(f, disparity)),
            ("depth", depth, mscs_twin.score.depth(f, depth))]:
        path = tmp_path / f"{kind}.tiff"
        assert cv2.imwrite(str(path), estimate.astype(np.float32))
        out = tmp_path / f"{kind}.json"
        subprocess.run([CLI, "score", kind, "--frame", str(rendered), "--estimate", str(path),
                        "--json", str(out)], check=True, stdout=subprocess.DEVNULL)
        theirs = json.loads(out.read_text())[kind]
        assert ours == theirs, kind
    # float64 and non-contiguous estimates are the same numbers; other dtypes and shapes refused.
    assert mscs_twin.score.disparity(f, disparity.astype(np.float64)) == \
        mscs_twin.score.disparity(f, disparity)
    wide = np.repeat(disparity, 2, axis=1)[:, ::2]
    assert not wide.flags.c_contiguous
    assert mscs_twin.score.disparity(f, wide) == mscs_twin.score.disparity(f, disparity)
    with pytest.raises(mscs_twin.InputError, match="float"):
        mscs_twin.score.disparity(f, np.zeros(f.disparity.shape, np.int32))
    with pytest.raises(mscs_twin.InputError, match="H x W"):
        mscs_twin.score.disparity(f, np.zeros((3,) + f.disparity.shape, np.float32))
    with pytest.raises(mscs_twin.InputError):
        mscs_twin.score.disparity(f, np.zeros((10, 10), np.float32))  # another size
    with pytest.raises(mscs_twin.InputError, match="sign"):
        mscs_twin.score.disparity(f, disparity, sign="up")


def test_the_opencv_sgbm_example_runs_and_scores(capsys):
    import importlib.util
    import pathlib
    path = pathlib.Path(__file__).parents[1] / "examples" / "score_opencv_sgbm.py"
    spec = importlib.util.spec_from_file_location("score_opencv_sgbm", path)
    example = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(example)
    figures = example.main(["score_opencv_sgbm.py", "4"])
    # A real matcher on raw converged views: some pixels right, many wrong, never a perfect score.
    assert 0 < figures["valid_fraction"] <= 1
    assert 0 < figures["median_abs"] < 10
    assert "score" in capsys.readouterr().out


def test_pipeline_disparity_is_the_clis_bytes(rendered, tmp_path):
    f = mscs_twin.Bench.default(set=SMALL).render(0)
    options = {"min_disparity": -16, "num_disparities": 32, "block_size": 5}
    ours = mscs_twin.pipeline.disparity(f.left, f.right, **options)
    out = tmp_path / "d.tiff"
    subprocess.run([CLI, "disparity", "--left", str(rendered / "left.png"), "--right",
                    str(rendered / "right.png"), "--out", str(out), "--min-disparity", "-16",
                    "--num-disparities", "32", "--block-size", "5"], check=True,
                   stdout=subprocess.DEVNULL)
    theirs = read(out)
    assert ours.dtype == np.float32 and ours.shape == theirs.shape
    assert np.array_equal(ours.view(np.uint32), theirs.view(np.uint32))
    # Grey views match as the CLI's grey conversion does.
    grey = [cv2.cvtColor(v, cv2.COLOR_RGB2GRAY) for v in (f.left, f.right)]
    assert np.array_equal(mscs_twin.pipeline.disparity(*grey, **options).view(np.uint32),
                          theirs.view(np.uint32))
    with pytest.raises(mscs_twin.InputError, match="unknown option 'blocksize'"):
        mscs_twin.pipeline.disparity(f.left, f.right, blocksize=5)
    with pytest.raises(mscs_twin.InputError, match="num.disparities"):
        mscs_twin.pipeline.disparity(f.left, f.right, num_disparities=17)
    with pytest.raises(mscs_twin.InputError, match="wrong type"):
        mscs_twin.pipeline.disparity(f.left, f.right, block_size="five")
    with pytest.raises(mscs_twin.InputError, match="uint8"):
        mscs_twin.pipeline.disparity(f.left.astype(np.float32), f.right)
    with pytest.raises(mscs_twin.InputError, match="but right"):
        mscs_twin.pipeline.disparity(f.left, f.right[:-1])
