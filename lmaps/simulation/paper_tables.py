"""Tables 3 and 4 of the paper (correct / incorrect map entries), transcribed.

Source: Stolka & Henrich, "Using Maps from Local Sensors for Volume-Removing Tools",
Section V (also ../shared/paper/tables.json). Brownian partial is "one example run".
"""

from __future__ import annotations

from lmaps.mapping.voxel_map import LEVELS

# PAPER[path][exploration][view] = [(correct, incorrect) per level in LEVELS order]
PAPER: dict[str, dict[str, dict[str, list[tuple[int, int]]]]] = {
    "brownian": {
        "partial": {
            "ptm": [(12261, 3362), (15791, 3836), (13847, 1776), (17351, 2276)],
            "tfm": [(13358, 2265), (17669, 1958), (15149, 474), (18399, 1228)],
        },
        "complete": {
            "ptm": [(50707, 13281), (50246, 13754), (56402, 7586), (54978, 9022)],
            "tfm": [(63986, 2), (64000, 0), (63988, 0), (64000, 0)],
        },
    },
    "raster": {
        "partial": {
            "ptm": [(28160, 7520), (28182, 9138), (35680, 0), (35666, 1654)],
            "tfm": [(24480, 11200), (32622, 4698), (32000, 3680), (36959, 361)],
        },
        "complete": {
            "ptm": [(44800, 19200), (43200, 20800), (54400, 9600), (61979, 2021)],
            "tfm": [(24236, 39764), (44894, 19106), (33836, 30164), (64000, 0)],
        },
    },
}


def paper_value(path: str, exploration: str, view: str, level: str) -> tuple[int, int]:
    return PAPER[path][exploration][view][list(LEVELS).index(level)]
