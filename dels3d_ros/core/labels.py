"""The semantic class table: the paper's Zpark and Dlake classes, and id maps from real datasets.

Id 0 means "no label" everywhere (void pixels, empty render pixels). Ids are uint8.
Loss weights follow the authors' released code: poles, traffic lights and signs 100; curb and
fence 10; sky 0.1; moving objects 0; everything else 1.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class SemanticClass:
    id: int
    name: str
    color: tuple[int, int, int]
    is_static: bool = True
    is_road: bool = False
    loss_weight: float = 1.0

    @property
    def in_map(self) -> bool:
        """A class a 3D map can hold: static, not sky, not void."""
        return self.is_static and self.id != 0 and self.name != "sky"


def _c(id_, name, color, *, static=True, road=False, weight=1.0) -> SemanticClass:
    return SemanticClass(id_, name, color, static, road, weight)


# Zpark classes (paper Table 3) first, then the Dlake additions (movers, wall, dustbin, road pile).
CLASSES: tuple[SemanticClass, ...] = (
    _c(0, "void", (0, 0, 0), weight=0.0),
    _c(1, "sky", (70, 130, 180), weight=0.1),
    _c(2, "car-lane", (128, 64, 128), road=True),
    _c(3, "ped-lane", (244, 35, 232), road=True),
    _c(4, "bike-lane", (0, 128, 192), road=True),
    _c(5, "curb", (196, 196, 196), weight=10.0),
    _c(6, "traffic-cone", (255, 128, 0)),
    _c(7, "traffic-stack", (192, 128, 64)),
    _c(8, "traffic-fence", (190, 153, 153), weight=10.0),
    _c(9, "light-pole", (153, 153, 153), weight=100.0),
    _c(10, "traffic-light", (250, 170, 30), weight=100.0),
    _c(11, "tele-pole", (128, 96, 64), weight=100.0),
    _c(12, "traffic-sign", (220, 220, 0), weight=100.0),
    _c(13, "billboard", (255, 64, 160)),
    _c(14, "temp-building", (150, 100, 100)),
    _c(15, "building", (70, 70, 70)),
    _c(16, "security-stand", (64, 0, 128)),
    _c(17, "plants", (107, 142, 35)),
    _c(18, "object", (160, 120, 0)),
    _c(19, "wall", (102, 102, 156)),
    _c(20, "dustbin", (0, 160, 160)),
    _c(21, "road-pile", (0, 0, 192)),
    _c(22, "car", (0, 0, 142), static=False, weight=0.0),
    _c(23, "motorbicycle", (0, 0, 230), static=False, weight=0.0),
    _c(24, "bicycle", (119, 11, 32), static=False, weight=0.0),
    _c(25, "person", (220, 20, 60), static=False, weight=0.0),
    _c(26, "rider", (255, 0, 0), static=False, weight=0.0),
    _c(27, "truck", (0, 0, 70), static=False, weight=0.0),
    _c(28, "bus", (0, 60, 100), static=False, weight=0.0),
    _c(29, "tricycle", (128, 128, 192), static=False, weight=0.0),
)


@dataclass(frozen=True)
class ClassTable:
    """An ordered set of classes with vectorised lookups by id."""

    classes: tuple[SemanticClass, ...] = CLASSES

    def __post_init__(self) -> None:
        ids = [c.id for c in self.classes]
        if len(set(ids)) != len(ids):
            raise ValueError(f"class table: duplicate ids in {sorted(ids)}")
        if any(not 0 <= i <= 255 for i in ids):
            raise ValueError("class table: ids must fit in uint8 (0..255)")

    def __len__(self) -> int:
        return len(self.classes)

    def __getitem__(self, class_id: int) -> SemanticClass:
        for c in self.classes:
            if c.id == class_id:
                return c
        raise KeyError(f"class id {class_id} is not in the class table")

    def by_name(self, name: str) -> SemanticClass:
        for c in self.classes:
            if c.name == name:
                return c
        raise KeyError(f"class {name!r} is not in the class table")

    @property
    def ids(self) -> np.ndarray:
        return np.array([c.id for c in self.classes], dtype=np.uint8)

    def _lut(self, values: Sequence, dtype, fill) -> np.ndarray:
        lut = np.full((256,) + np.shape(values[0]), fill, dtype=dtype)
        for c, v in zip(self.classes, values, strict=False):
            lut[c.id] = v
        return lut

    def valid_mask(self, labels: np.ndarray) -> np.ndarray:
        """True where a label id belongs to the table."""
        return self._lut([True] * len(self), bool, False)[labels]

    def road_mask(self, labels: np.ndarray) -> np.ndarray:
        return self._lut([c.is_road for c in self.classes], bool, False)[labels]

    def static_mask(self, labels: np.ndarray) -> np.ndarray:
        return self._lut([c.is_static for c in self.classes], bool, False)[labels]

    def map_mask(self, labels: np.ndarray) -> np.ndarray:
        """True where a label is a class a map can hold: the denominator of render coverage and accuracy."""
        return self._lut([c.in_map for c in self.classes], bool, False)[labels]

    def loss_weights(self) -> np.ndarray:
        """Per-id loss weight lookup table, shape (256,)."""
        return self._lut([c.loss_weight for c in self.classes], np.float32, 0.0)

    def colorize(self, labels: np.ndarray) -> np.ndarray:
        """Label image (H, W) -> RGB image (H, W, 3) uint8."""
        return self._lut([c.color for c in self.classes], np.uint8, 0)[labels]

    def to_records(self) -> list[dict]:
        return [
            {"id": c.id, "name": c.name, "color": list(c.color), "static": c.is_static,
             "road": c.is_road, "loss_weight": c.loss_weight}
            for c in self.classes
        ]

    @classmethod
    def from_records(cls, records: Sequence[Mapping]) -> ClassTable:
        """Inverse of to_records; raises ValueError naming the bad record."""
        out = []
        for i, r in enumerate(records):
            try:
                color = tuple(int(v) for v in r["color"])
                if len(color) != 3:
                    raise ValueError("color must have 3 components")
                out.append(SemanticClass(int(r["id"]), str(r["name"]), color, bool(r["static"]),
                                         bool(r["road"]), float(r["loss_weight"])))
            except (KeyError, TypeError, ValueError) as e:
                raise ValueError(f"classes[{i}]: {e}") from None
        return cls(tuple(out))


DEFAULT_TABLE = ClassTable()

# KITTI-360 semantic ids (kitti360scripts/helpers/labels.py) -> our names. Unlisted ids map to void.
KITTI360_TO_NAME: dict[int, str] = {
    7: "car-lane", 9: "car-lane", 8: "ped-lane", 6: "ped-lane", 11: "building", 12: "wall",
    13: "traffic-fence", 14: "traffic-fence", 15: "building", 16: "building", 17: "light-pole",
    18: "light-pole", 19: "traffic-light", 20: "traffic-sign", 21: "plants", 22: "plants",
    23: "sky", 24: "person", 25: "rider", 26: "car", 27: "truck", 28: "bus", 29: "truck",
    30: "truck", 31: "bus", 32: "motorbicycle", 33: "bicycle", 34: "building", 35: "traffic-fence",
    36: "traffic-sign", 37: "light-pole", 38: "light-pole", 39: "dustbin", 40: "object",
    41: "object", 42: "temp-building", 43: "car", 44: "object", 4: "object",
}

# ApolloScape scene-parsing ids (its labels_apollo.py) -> our names; *_group ids map like singles.
APOLLOSCAPE_TO_NAME: dict[int, str] = {
    17: "sky", 33: "car", 34: "motorbicycle", 35: "bicycle", 36: "person", 37: "rider",
    38: "truck", 39: "bus", 40: "tricycle", 49: "car-lane", 50: "ped-lane", 65: "traffic-cone",
    66: "road-pile", 67: "traffic-fence", 81: "traffic-light", 82: "light-pole",
    83: "traffic-sign", 84: "wall", 85: "dustbin", 86: "billboard", 97: "building",
    98: "building", 99: "building", 100: "building", 113: "plants", 161: "car",
    162: "motorbicycle", 163: "bicycle", 164: "person", 165: "rider", 166: "truck", 167: "bus",
    168: "tricycle",
}


# DeLS-3D's Zpark release (its dataset/zpark.py class_names, ids 0..36) -> our names. Facts: the ids and names.
# Our choices: unknown-* classes, background and 28-29 are void; newstand a temp-building, policestand a
# security-stand, bus-stop-sign a traffic-sign, unknown-road-side-obj an object, unknown-plants plants.
ZPARK_TO_NAME: dict[int, str] = {
    1: "sky", 2: "car", 3: "bicycle", 4: "person", 5: "rider", 7: "car-lane", 8: "ped-lane", 9: "bike-lane",
    12: "curb", 14: "traffic-cone", 15: "traffic-stack", 16: "traffic-fence", 17: "object", 18: "light-pole",
    19: "traffic-light", 20: "tele-pole", 21: "traffic-sign", 22: "billboard", 23: "traffic-sign",
    24: "temp-building", 25: "building", 26: "temp-building", 27: "security-stand", 30: "plants", 31: "plants",
    32: "car", 33: "motorbicycle", 34: "bicycle", 35: "person", 36: "rider",
}


def id_mapping(source_to_name: Mapping[int, str], table: ClassTable = DEFAULT_TABLE) -> np.ndarray:
    """Lookup table (256,) uint8 from a dataset's class ids to this table's ids; unknown -> 0."""
    lut = np.zeros(256, dtype=np.uint8)
    for src, name in source_to_name.items():
        lut[src] = table.by_name(name).id
    return lut


@dataclass(frozen=True)
class LabelMapping:
    """A dataset's class ids (any int) -> this table's ids. Strict: an id without an entry is an error (a user's
    --class-map); else it maps to void (a published table, whose unlisted ids are unlabelled or unknown)."""

    ids: Mapping[int, int]
    source: str                   # where the mapping came from, for errors
    strict: bool = True

    @classmethod
    def from_names(cls, source_to_name: Mapping, source: str, strict: bool = True,
                   table: ClassTable = DEFAULT_TABLE) -> LabelMapping:
        """From {their id: our class name}; ValueError naming the entry that is not an int id or our class."""
        ids = {}
        for key, name in source_to_name.items():
            if isinstance(key, bool) or not isinstance(key, int):
                raise ValueError(f"{source}: key {key!r}: expected an integer class id")
            try:
                ids[key] = table.by_name(str(name)).id
            except KeyError:
                raise ValueError(f"{source}: {key}: {name!r} is not a class name "
                                 f"(one of {[c.name for c in table.classes]})") from None
        return cls(ids, source, strict)

    def __call__(self, labels: np.ndarray, where: str) -> np.ndarray:
        """labels mapped to uint8 ids; ValueError naming `where`, the unmapped ids and their point count."""
        labels = np.asarray(labels).ravel()
        keys = np.array(sorted(self.ids), dtype=np.int64)
        values = np.array([self.ids[k] for k in keys.tolist()], dtype=np.uint8)
        pos = np.clip(np.searchsorted(keys, labels), 0, max(len(keys) - 1, 0))
        known = keys[pos] == labels if len(keys) else np.zeros(len(labels), bool)
        if self.strict and not known.all():
            bad = np.unique(labels[~known])
            raise ValueError(f"{where}: label ids {bad[:10].tolist()}{' ...' if len(bad) > 10 else ''} "
                             f"({int((~known).sum())} points) have no entry in {self.source}")
        return np.where(known, values[pos] if len(keys) else 0, 0).astype(np.uint8)


# The published tables `--class-map` takes by name; their unlisted ids are void.
CLASS_MAPS: dict[str, Mapping[int, str]] = {"kitti360": KITTI360_TO_NAME, "apolloscape": APOLLOSCAPE_TO_NAME,
                                            "zpark": ZPARK_TO_NAME}


def color_keys(rgb: np.ndarray) -> np.ndarray:
    """(..., 3) uint8 RGB -> (...) int64 r << 16 | g << 8 | b: a colour as one id, for colour-coded labels."""
    rgb = np.asarray(rgb, np.int64)
    return rgb[..., 0] << 16 | rgb[..., 1] << 8 | rgb[..., 2]
