"""Semantic class ids of scene shapes (a leaf: imports nothing of the project)."""

from __future__ import annotations

# Semantic class ids (0 = background / no hit). Stable: shards store these integers.
SEMANTIC_CLASSES: dict[int, str] = {
    0: "background",
    1: "floor",
    2: "wall",
    3: "ceiling",
    4: "window",
    5: "door",
    6: "conveyor",
    7: "tote",
    8: "pallet",
    9: "box_package",
    10: "poly_bag",
    11: "label",
    12: "tape",
    13: "structure",
    14: "table",
    15: "chair",
    16: "shelf",
    17: "sofa",
    18: "lamp",
    19: "small_object",
    20: "decor",
    21: "road",
    22: "sidewalk",
    23: "road_marking",
    24: "building",
    25: "car",
    26: "pole",
    27: "vegetation",
}
SEMANTIC_IDS: dict[str, int] = {v: k for k, v in SEMANTIC_CLASSES.items()}
