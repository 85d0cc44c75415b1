"""The package's pipeline steps, scores and datasets against the CLI: the same bytes for clouds,
disparities, labels and dataset samples, the same figures for register, locate and the scores.
Run by ctest (python_package) with PYTHONPATH=<build>/python and MSCS_TWIN_CLI."""
import json
import os
import pathlib
import re
import subprocess

import cv2
import numpy as np
import pytest

import mscs_twin

CLI = os.environ.get("MSCS_TWIN_CLI", "mscs-twin")
SRC = pathlib.Path(__file__).resolve().parents[3]
CALIB = SRC / "tests" / "fuzz" / "corpus" / "calibration"  # both for the default scene's 960 x 540
SEGMENTER = SRC / "assets" / "locate" / "model.pt"
PHOTO = SRC / "assets" / "real_skull_photos" / "IMG_3024.png"  # one that locate finds


def cli(*args, **kw):
    return subprocess.run([CLI, *map(str, args)], check=True, stdout=subprocess.PIPE,
                          stderr=subprocess.PIPE, text=True, **kw)


def read(path, flags=cv2.IMREAD_UNCHANGED):
    image = cv2.imread(str(path), flags)
    assert image is not None, path
    return image


def same_floats(a, b):
    """Bit for bit, NaN included."""
    return a.dtype == b.dtype and a.shape == b.shape and np.array_equal(
        a.view(np.uint32), b.view(np.uint32))


def same_cloud(a, b):
    return (sorted(a) == sorted(b) and same_floats(a["points"], b["points"]) and
            all(np.array_equal(a[k], b[k]) for k in a if k != "points"))


@pytest.fixture(scope="module")
def frame_960(tmp_path_factory):
    """Frame 0 of the default scene at its 960 x 540, as the CLI writes it and in memory."""
    out = tmp_path_factory.mktemp("render960")
    cli("render", "--out", out / "r", "--frames", "1")
    return out / "r" / "frame_0000", mscs_twin.Bench.default().render(0)


@pytest.fixture(scope="module")
def skull(tmp_path_factory):
    """A procedural skull's `mscs-twin skull` folder (Cloud A, landmarks, plan)."""
    out = tmp_path_factory.mktemp("skull") / "s"
    cli("skull", "--seed", "5", "--out", out)
    return out


@pytest.mark.parametrize("kind", ["linear", "pinhole"])
def test_reconstruct_is_the_clis_cloud_and_disparity(frame_960, tmp_path, kind):
    files, f = frame_960
    calib = CALIB / ("%s_yaml" % kind)
    ours = mscs_twin.pipeline.reconstruct(f.left, f.right, str(calib))
    cli("reconstruct", "--left", files / "left.png", "--right", files / "right.png", "--calib",
        calib, "--out", tmp_path / "rec")
    assert ours["kind"] == kind
    assert same_floats(ours["disparity"], read(tmp_path / "rec" / "disparity.tiff"))
    assert same_cloud(ours["cloud"], mscs_twin.read_ply(str(tmp_path / "rec" / "cloud.ply")))
    assert len(ours["cloud"]["points"]) > 1000
    if kind == "linear":
        assert same_floats(ours["depth_lm"], read(tmp_path / "rec" / "depth_lm.tiff"))
        # Cloud B from the frame's exact labels, as --labels cuts it.
        cv2.imwrite(str(tmp_path / "labels.png"), f.labels_left)
        b = mscs_twin.pipeline.reconstruct(f.left, f.right, str(calib), labels=f.labels_left)
        cli("reconstruct", "--left", files / "left.png", "--right", files / "right.png",
            "--calib", calib, "--labels", tmp_path / "labels.png", "--out", tmp_path / "rec_b")
        assert same_cloud(b["cloud_b"], mscs_twin.read_ply(str(tmp_path / "rec_b" / "cloud_b.ply")))
        assert "labels" in b["cloud_b"] and len(b["cloud_b"]["points"]) > 100
    else:
        with pytest.raises(mscs_twin.InputError, match="linear-model calibration"):
            mscs_twin.pipeline.reconstruct(f.left, f.right, str(calib), labels=f.labels_left)
    with pytest.raises(mscs_twin.InputError, match="960x540"):
        mscs_twin.pipeline.reconstruct(f.left[:200], f.right[:200], str(calib))
    with pytest.raises(mscs_twin.InputError, match="no-such"):
        mscs_twin.pipeline.reconstruct(f.left, f.right, str(tmp_path / "no-such.yaml"))


def moved(cloud, t):
    """The cloud's points moved by the 4 x 4 transform t (float32, as a PLY holds them)."""
    p = cloud["points"].astype(np.float64) @ t[:3, :3].T + t[:3, 3]
    return dict(cloud, points=p.astype(np.float32))


def test_register_is_the_clis_result_and_finds_a_known_pose(skull, tmp_path):
    model = mscs_twin.read_ply(str(skull / "cloud_a.ply"))
    # The target: the model turned 20 deg about z and shifted (mm), its labels kept.
    a = np.radians(20)
    truth = np.eye(4)
    truth[:2, :2] = [[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]
    truth[:3, 3] = [1.5, -2.0, 0.7]
    cloud = moved(model, truth)
    mscs_twin.write_ply(str(tmp_path / "cloud.ply"), cloud)
    assert same_cloud(mscs_twin.read_ply(str(tmp_path / "cloud.ply")), cloud)
    options = {"method": "R", "ransac_iterations": 2000, "seed": 3}
    ours = mscs_twin.pipeline.register(cloud, model, **options)
    assert ours.success and bool(ours)
    r = np.asarray(ours.target_from_source)
    # Exact truth: the same points moved, so ICP ends on it (float32 points: micrometres).
    assert np.abs(r[:3, 3] - truth[:3, 3]).max() < 0.01
    assert np.degrees(np.arccos(np.clip((np.trace(r[:3, :3] @ truth[:3, :3].T) - 1) / 2, -1, 1))) \
        < 0.05
    run = cli("register", "--cloud", tmp_path / "cloud.ply", "--model", skull / "cloud_a.ply",
              "--method", "R", "--ransac-iterations", "2000", "--seed", "3")
    theirs = json.loads(run.stdout)
    for k in ("time_ms", "cloud", "model", "frames"):
        theirs.pop(k)
    mine = dict(ours.json)
    mine.pop("time_ms")
    assert mine == theirs
    assert ours.fitness == theirs["fitness"] and ours.reason == theirs["reason"]
    # Options are register's flags: a wrong one, or one out of range, is one line naming it.
    with pytest.raises(mscs_twin.InputError, match="ransac-iteration"):
        mscs_twin.pipeline.register(cloud, model, ransac_iteration=10)
    with pytest.raises(mscs_twin.InputError, match="--ransac-iterations"):
        mscs_twin.pipeline.register(cloud, model, ransac_iterations=0)
    with pytest.raises(mscs_twin.InputError, match="--method"):
        mscs_twin.pipeline.register(cloud, model, method="Z")
    with pytest.raises(mscs_twin.InputError, match="colors"):
        mscs_twin.pipeline.register({"points": cloud["points"]}, model)
    with pytest.raises(mscs_twin.InputError, match="N x 3"):
        mscs_twin.pipeline.register(dict(cloud, points=cloud["points"][:, :2]), model)
    with pytest.raises(mscs_twin.InputError, match="^model: "):
        mscs_twin.pipeline.register(cloud, {k: v[:5] for k, v in model.items()})


def test_score_registration_is_the_clis_per_frame_figures(skull, tmp_path):
    scene = (SRC / "scenes" / "skull_sequence.yaml").read_text()
    scene = scene.replace("    seed: 5\n", "    folder: %s\n" % skull)
    assert "folder:" in scene
    (tmp_path / "seq.yaml").write_text(scene)
    small = {"rig.sensor.binning": 8}
    f = mscs_twin.Bench.from_file(str(tmp_path / "seq.yaml"), set=small).render(0)
    cli("render", tmp_path / "seq.yaml", "--frames", "1", "--out", tmp_path / "r", "--set",
        "rig.sensor.binning=8")
    # An estimate 0.2 mm and 1 deg off the exact pose.
    a = np.radians(1.0)
    off = np.eye(4)
    off[1:3, 1:3] = [[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]
    off[:3, 3] = [0.2, 0, 0]
    estimate = np.asarray(f.poses["skull"]) @ off
    ours = mscs_twin.score.registration(f, estimate, str(skull))
    assert ours["e_r_deg"] == pytest.approx(1.0, abs=1e-6)
    assert ours["e_t_mm"] > 0.19
    (tmp_path / "poses.json").write_text(json.dumps(
        {"poses": [{"frame": 0, "target_from_source": estimate.tolist()}]}))
    cli("score", "registration", "--sequence", tmp_path / "r", "--estimates",
        tmp_path / "poses.json", "--model-dir", skull, "--json", tmp_path / "s.json")
    theirs = json.loads((tmp_path / "s.json").read_text())["per_frame"][0]
    assert {k: v for k, v in theirs.items() if k not in ("frame", "success")} == ours
    with pytest.raises(mscs_twin.InputError, match="rigid"):
        mscs_twin.score.registration(f, estimate * 2, str(skull))
    with pytest.raises(mscs_twin.InputError, match="4 x 4"):
        mscs_twin.score.registration(f, estimate[:3], str(skull))
    with pytest.raises(mscs_twin.InputError):
        mscs_twin.score.registration(f, estimate, str(tmp_path / "no-such"))


def test_segment_locate_and_score_segmentation_are_the_clis(frame_960, tmp_path):
    files, f = frame_960
    seg = mscs_twin.Segmenter(str(SEGMENTER))
    ours = seg.segment(f.left)
    cli("segment", "--image", files / "left.png", "--model", SEGMENTER, "--out",
        tmp_path / "l.png")
    theirs = read(tmp_path / "l.png")
    assert ours.dtype == np.uint8 and np.array_equal(ours, theirs)
    assert np.array_equal(mscs_twin.pipeline.segment(f.left, str(SEGMENTER)), theirs)
    # score.segmentation is score segmentation's figures.
    cli("score", "segmentation", "--frame", files, "--estimate", tmp_path / "l.png", "--json",
        tmp_path / "s.json")
    assert mscs_twin.score.segmentation(f, ours) == \
        json.loads((tmp_path / "s.json").read_text())["segmentation"]
    assert mscs_twin.score.segmentation(f, f.labels_left)["miou"] == 1.0
    with pytest.raises(mscs_twin.InputError, match="uint8"):
        mscs_twin.score.segmentation(f, ours.astype(np.int32))
    # locate on a real photograph, as `locate --json`.
    photo = cv2.cvtColor(read(PHOTO, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
    found = mscs_twin.pipeline.locate(photo, pixel_um=22.21)
    cli("locate", "--image", PHOTO, "--pixel-um", "22.21", "--json", tmp_path / "loc.json")
    theirs = json.loads((tmp_path / "loc.json").read_text())
    theirs.pop("image")
    assert found == theirs and found["success"]
    with pytest.raises(mscs_twin.InputError, match="pixel_um"):
        mscs_twin.pipeline.locate(photo, pixel_um=0)
    with pytest.raises(mscs_twin.InputError, match="no-such"):
        mscs_twin.Segmenter(str(tmp_path / "no-such.pt"))


def small_dataset_config(tmp_path):
    """The project's dataset config on a small surgical field (128 x 72 samples)."""
    scene = (SRC / "scenes" / "surgical_field.yaml").read_text()
    scene = scene.replace("width_px: 1920, height_px: 1080", "width_px: 256, height_px: 144")
    (tmp_path / "field.yaml").write_text(scene)
    config = (SRC / "scenes" / "dataset.yaml").read_text()
    config = re.sub(r"(?m)^base_scene: .*$", "base_scene: field.yaml", config)
    config = config.replace("ct_dir: ../assets", "ct_dir: %s/assets" % SRC)
    config = re.sub(r"(?m)^  ct_fraction: .*$", "  ct_fraction: 0.0", config)
    config = re.sub(r"(?m)^test_fraction: .*$", "test_fraction: 0.3", config)  # both splits in 5
    (tmp_path / "dataset.yaml").write_text(config)
    return tmp_path / "dataset.yaml"


def test_datasets_are_the_files_dataset_writes(tmp_path):
    config = small_dataset_config(tmp_path)
    count = 5
    cli("dataset", "--config", config, "--count", count, "--out", tmp_path / "ds")
    on_disk = mscs_twin.Dataset(str(tmp_path / "ds"), split=None)
    made = mscs_twin.GeneratedDataset(str(config), split=None, count=count)
    assert len(on_disk) == len(made) == count  # one view a sample in this config
    for i in range(len(made)):
        a, b = on_disk[i], made[i]
        assert sorted(a) == sorted(b)
        assert (a["index"], a["split"], a["name"]) == (b["index"], b["split"], b["name"])
        assert np.array_equal(a["image"], b["image"]) and a["image"].shape[2] == 3
        assert np.array_equal(a["labels"], b["labels"])
        assert same_floats(a["depth"], b["depth"])
        assert on_disk.meta(i) == made.meta(i)
        assert all(v.flags.writeable for v in (a["image"], b["image"], b["depth"]))
    # The splits without rendering: the same samples in each.
    for split in ("train", "test"):
        names = [on_disk[i]["name"] for i in range(count) if on_disk[i]["split"] == split]
        sub = mscs_twin.Dataset(str(tmp_path / "ds"), split=split)
        gen = mscs_twin.GeneratedDataset(str(config), split=split, count=count)
        assert [sub[i]["name"] for i in range(len(sub))] == names
        assert [gen._items[i][0] for i in range(len(gen))] == [int(n) for n in names]
    both = mscs_twin.Dataset(str(tmp_path / "ds"), split=None)
    train = mscs_twin.Dataset(str(tmp_path / "ds"), split="train")
    test = mscs_twin.Dataset(str(tmp_path / "ds"), split="test")
    assert len(both) == len(train) + len(test) == count and len(train) and len(test)
    # The image file is the sample's RGB pixels.
    first = train[0]
    sample, view = train.meta(0)
    assert sample["split"] == "train" and sample["index"] == first["index"]
    path = tmp_path / "ds" / "images_prepped_train" / view["image"]
    assert np.array_equal(cv2.cvtColor(read(path, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB),
                          first["image"])
    assert first["image"].shape == (72, 128, 3) and view["view"] == "left"
    with pytest.raises(IndexError):
        train[len(train)]
    with pytest.raises(mscs_twin.InputError, match="split"):
        mscs_twin.Dataset(str(tmp_path / "ds"), split="val")
    with pytest.raises(mscs_twin.InputError, match="not a dataset folder"):
        mscs_twin.Dataset(str(tmp_path))
    with pytest.raises(mscs_twin.InputError, match="count"):
        mscs_twin.GeneratedDataset(str(config), count=0)
    with pytest.raises(mscs_twin.InputError, match="no-such"):
        mscs_twin.GeneratedDataset(str(tmp_path / "no-such.yaml"))


def example(name):
    import importlib.util
    path = pathlib.Path(__file__).parents[1] / "examples" / name
    spec = importlib.util.spec_from_file_location(name[:-3], path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_baseline_sweep_example_plots_three_baselines(tmp_path):
    figures = example("sweep_baseline.py").main(["sweep_baseline.py", str(tmp_path / "plot.png")])
    assert len(figures) == 3
    assert all(0 < f["rmse"] < 1 for f in figures)  # mm: the pinhole pipeline on the twin
    assert (tmp_path / "plot.png").stat().st_size > 10000


def test_the_torch_dataloader_example_batches_generated_samples(tmp_path):
    pytest.importorskip("torch")
    config = small_dataset_config(tmp_path)
    batches = example("torch_dataloader.py").main(["torch_dataloader.py", str(config), "4"])
    assert batches and all(b["image"].shape[1:] == (3, 72, 128) for b in batches)
    # The default collation batches the items as they are (arrays and names).
    import torch
    loader = torch.utils.data.DataLoader(
        mscs_twin.GeneratedDataset(str(config), count=4, threads=1), batch_size=2, num_workers=2)
    first = next(iter(loader))
    assert first["image"].shape == (2, 72, 128, 3) and first["image"].dtype == torch.uint8


def test_the_readmes_five_lines_score_a_disparity(capsys):
    readme = (SRC / "README.md").read_text()
    section = readme[readme.index("## From Python"):]
    code = section[section.index("```python\n") + 10:section.index("```\n", 10)]
    assert len([l for l in code.splitlines() if l.strip()]) == 5
    exec(compile(code, "README.md", "exec"), {})
    printed = capsys.readouterr().out
    figures = eval(printed)  # the dict score.disparity returned, as printed
    assert 0 < figures["valid_fraction"] <= 1 and figures["rmse"] > 0
