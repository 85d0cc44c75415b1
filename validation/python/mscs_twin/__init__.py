"""The MSCS digital twin's bench from Python: scenes rendered to NumPy arrays with exact truth.

    import mscs_twin
    bench = mscs_twin.Bench.default()
    frame = bench.render(0)          # frame.left: H x W x 3 uint8 RGB, frame.depth_left: mm

Frames and units: docs/python.md. Errors in the input are mscs_twin.InputError (a ValueError)
with the command line's one-line messages.
"""
import copy
import json
import os
import shutil
import tempfile

from ._core import (Bench, Frame, InputError, Registration, Segmenter, exact_pinhole_calibration,
                    pipeline, read_ply, score, write_ply)
from . import _core

__all__ = ["Bench", "Dataset", "Frame", "GeneratedDataset", "InputError", "Registration",
           "Segmenter", "exact_pinhole_calibration", "pipeline", "read_ply", "score", "write_ply"]

_SPLITS = ("train", "test")


def _index(i, n):
    if not isinstance(i, int) and hasattr(i, "__index__"):
        i = i.__index__()
    if not isinstance(i, int) or not -n <= i < n:
        raise IndexError("dataset item %r of %d" % (i, n))
    return i


def _check_split(split):
    if split is not None and split not in _SPLITS:
        raise InputError("split: '%s' is not train, test or None (both)" % (split,))


class Dataset:
    """A folder `mscs-twin dataset` wrote, as a map-style dataset of its images.

    Each item is one view's image with its exact truth: {"image": H x W x 3 uint8 RGB (the
    file's pixels), "labels": H x W uint8 class ids, "depth": H x W float32 z in that camera's
    frame (mm, NaN: no surface), "index": the sample's index, "split", "name" (the file stem)}:
    arrays and names only, so that torch.utils.data.DataLoader's default collation batches them
    (this module never imports torch). meta(i) gives item i's sample entry of meta/<stem>.json
    and its view's (camera, cam_from_skull, bregma_px, ...). Items are ordered by sample index,
    then left before right. Only finished samples count (meta/<stem>.json is written last), so
    an interrupted run's folder can be read.
    """

    def __init__(self, folder, split="train"):
        _check_split(split)
        self.folder = os.fspath(folder)
        meta_dir = os.path.join(self.folder, "meta")
        if not os.path.isdir(meta_dir):
            raise InputError("%s: not a dataset folder (no meta/; `mscs-twin dataset` makes one)"
                             % self.folder)
        self._items = []
        for name in sorted(os.listdir(meta_dir)):
            if not name.endswith(".json") or name.startswith("."):
                continue
            path = os.path.join(meta_dir, name)
            try:
                with open(path) as f:
                    meta = json.load(f)
            except (OSError, ValueError) as e:
                raise InputError("%s: %s" % (path, e)) from None
            if split is not None and meta.get("split") != split:
                continue
            for view in meta["views"]:
                self._items.append((meta, view))
        self._items.sort(key=lambda mv: (mv[0]["index"], mv[1]["view"]))

    def __len__(self):
        return len(self._items)

    def __getitem__(self, i):
        meta, view = self._items[_index(i, len(self))]
        split = meta["split"]
        images = os.path.join(self.folder, "images_prepped_" + split)
        image, labels, depth = _core._read_dataset_view(
            os.path.join(images, view["image"]),
            os.path.join(self.folder, "annotations_prepped_" + split, view["annotation"]),
            os.path.join(images, view["depth"]))
        return {"image": image, "labels": labels, "depth": depth, "index": meta["index"],
                "split": split, "name": os.path.splitext(view["annotation"])[0]}

    def meta(self, i):
        """(sample, view): item i's meta/<stem>.json and its entry in that file's "views"."""
        return self._items[_index(i, len(self))]


class GeneratedDataset:
    """The samples `mscs-twin dataset --config CONFIG --count COUNT` would write, made on demand.

    Items (and meta(i)) are those of Dataset(folder, split) over
    that folder, the same pixels and the same truth, without the files: sample i's split is drawn from (seed, i) alone, so the items are
    the views of the samples i < count in `split` (None: both). Rendering releases the GIL. The
    micro-CT strains' specimens the config may draw are made once, in `specimens` (default: a
    temporary folder removed with this object), before any item. A DataLoader's workers (fork or
    spawn) each make their own renderer.
    """

    def __init__(self, config, split="train", count=100, specimens=None, threads=0):
        _check_split(split)
        if not isinstance(count, int) or count < 1:
            raise InputError("count must be an integer >= 1, got %r" % (count,))
        # Absolute: a worker, or a later call after os.chdir, resolves them alike.
        self.config = os.path.abspath(os.fspath(config))
        self.split = split
        self.count = count
        self.threads = threads
        self._own_specimens = specimens is None
        self._owner_pid = os.getpid()
        self.specimens = (tempfile.mkdtemp(prefix="mscs_twin_specimens_")
                          if specimens is None else os.path.abspath(os.fspath(specimens)))
        self._generator = None
        self._last = None  # (index, views not handed out yet, meta): one render for both views
        self._pid = None
        generator = self._make()
        views = generator.views()
        self._items = [(i, v) for i in range(count)
                       if split is None or generator.is_test(i) == (split == "test")
                       for v in range(len(views))]
        generator.make_specimens()

    def _make(self):
        # One renderer per process: a forked worker must not share its parent's.
        if self._generator is None or self._pid != os.getpid():
            self._generator = _core._DatasetGenerator(self.config, self.specimens, self.threads)
            self._pid = os.getpid()
        return self._generator

    def _view(self, index, view):
        # Each rendered view is handed out once (the caller may change its arrays in place); the
        # other view of the same sample waits for its turn.
        if (self._last is None or self._last[0] != index or self._pid != os.getpid() or
                self._last[1][view] is None):
            views, meta = self._make().sample(index)
            self._last = (index, list(views), meta)
        item = self._last[1][view]
        self._last[1][view] = None
        return item

    def __getstate__(self):
        state = dict(self.__dict__)
        state["_generator"] = None
        state["_last"] = None
        state["_own_specimens"] = False  # only the object that made the folder removes it
        return state

    def __len__(self):
        return len(self._items)

    def __getitem__(self, i):
        index, view = self._items[_index(i, len(self))]
        return self._view(index, view)

    def meta(self, i):
        """(sample, view): what meta/<stem>.json of item i's sample holds, and its view's entry."""
        index, view = self._items[_index(i, len(self))]
        if self._last is not None and self._last[0] == index and self._pid == os.getpid():
            meta = copy.deepcopy(self._last[2])
        else:
            meta = self._make().sample(index)[1]
        return meta, meta["views"][view]

    def __del__(self):
        if getattr(self, "_own_specimens", False) and self._owner_pid == os.getpid():
            shutil.rmtree(self.specimens, ignore_errors=True)
