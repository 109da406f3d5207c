"""The folder layout of an AOI (the EOGS / DFC2019 layout, docs/data.md), named once: the data
root's sub-folders and the files of the truth and masks folders. The AOI readers, the input
hashes, the synthetic generator, the importer and the truth reader all go through it.

    <root>/images/<AOI>/*.tif
    <root>/rpcs/<AOI>/*.json, train.txt, test.txt
    <root>/truth/<AOI>/<AOI>_DSM.tif, <AOI>_DSM.txt, <AOI>_CLS[_v2].tif, <AOI>_WATER.png
    <root>/masks/tree_masks/<AOI>.png, <root>/masks/vis_masks/<AOI>.tif

A leaf of ``metrics`` (it imports nothing of the project), so ``bench`` uses it too.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

IMAGES, RPCS, TRUTH, MASKS = "images", "rpcs", "truth", "masks"
AOI_FOLDERS = (IMAGES, RPCS, TRUTH)  # the per-AOI folders of a data root
SPLITS = ("train", "test")


def split_file(split: str) -> str:
    """The list of an RPC folder's images of ``split`` (``train.txt``, ``test.txt``)."""
    return f"{split}.txt"


def truth_dsm_file(aoi: str) -> str:
    return f"{aoi}_DSM.tif"


def truth_grid_file(aoi: str) -> str:
    """``xoff yoff size res`` of the truth DSM (optional)."""
    return f"{aoi}_DSM.txt"


def truth_class_files(aoi: str) -> tuple[str, str]:
    """The class rasters, the first one found wins (``_v2`` before the original)."""
    return f"{aoi}_CLS_v2.tif", f"{aoi}_CLS.tif"


def truth_water_file(aoi: str) -> str:
    return f"{aoi}_WATER.png"


def tree_mask_file(masks_dir, aoi: str) -> Path:
    return Path(masks_dir) / "tree_masks" / f"{aoi}.png"


def vis_mask_file(masks_dir, aoi: str) -> Path:
    return Path(masks_dir) / "vis_masks" / f"{aoi}.tif"


@dataclass(frozen=True)
class AOIPaths:
    """The folders and files of AOI ``aoi`` under data root ``root``."""

    root: Path
    aoi: str

    def __init__(self, root, aoi: str):
        object.__setattr__(self, "root", Path(root))
        object.__setattr__(self, "aoi", aoi)

    def folder(self, kind: str) -> Path:
        """``<root>/<kind>/<AOI>`` for kind in :data:`AOI_FOLDERS`."""
        return self.root / kind / self.aoi

    @property
    def images(self) -> Path:
        return self.folder(IMAGES)

    @property
    def rpcs(self) -> Path:
        return self.folder(RPCS)

    @property
    def truth(self) -> Path:
        return self.folder(TRUTH)

    @property
    def masks(self) -> Path:
        """The masks folder of the data root (shared by its AOIs)."""
        return self.root / MASKS

    @property
    def truth_dsm(self) -> Path:
        return self.truth / truth_dsm_file(self.aoi)

    @property
    def tree_mask(self) -> Path:
        return tree_mask_file(self.masks, self.aoi)

    @property
    def vis_mask(self) -> Path:
        return vis_mask_file(self.masks, self.aoi)

    def has_truth(self) -> bool:
        return self.truth_dsm.exists()

