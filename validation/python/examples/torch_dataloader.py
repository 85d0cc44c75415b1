"""A PyTorch DataLoader over samples the bench generates on demand (no dataset folder).

    PYTHONPATH=build/python /usr/bin/python3 validation/python/examples/torch_dataloader.py \
        scenes/dataset.yaml 8

Two worker processes render in parallel; each batch holds images (N x 3 x H x W float in
[0, 1]), class ids (N x H x W int64) and depth (N x H x W float32 mm, NaN: no surface): the
pixels `mscs-twin dataset` would write for the same config and indices.
"""
import sys

import numpy as np
import torch
from torch.utils.data import DataLoader

import mscs_twin


def to_tensors(sample):
    return {"image": torch.from_numpy(np.ascontiguousarray(sample["image"].transpose(2, 0, 1)))
                         .float().div(255),
            "labels": torch.from_numpy(sample["labels"].astype(np.int64)),
            "depth": torch.from_numpy(sample["depth"].copy()),
            "index": sample["index"]}


class Tensors(torch.utils.data.Dataset):
    def __init__(self, samples):
        self.samples = samples

    def __len__(self):
        return len(self.samples)

    def __getitem__(self, i):
        return to_tensors(self.samples[i])


def main(argv):
    config = argv[1] if len(argv) > 1 else "scenes/dataset.yaml"
    count = int(argv[2]) if len(argv) > 2 else 8
    samples = mscs_twin.GeneratedDataset(config, split="train", count=count, threads=1)
    loader = DataLoader(Tensors(samples), batch_size=2, num_workers=2, shuffle=False)
    batches = []
    for batch in loader:
        print("batch: images %s, labels %s, classes seen %s" % (
            tuple(batch["image"].shape), tuple(batch["labels"].shape),
            sorted(torch.unique(batch["labels"]).tolist())))
        batches.append(batch)
    return batches


if __name__ == "__main__":
    main(sys.argv)
