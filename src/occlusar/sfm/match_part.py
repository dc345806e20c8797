"""One part of the matching stage's pairs, matched in a process of its own (`colmap_adapter.match_features`).

python -m occlusar.sfm.match_part DATABASE PAIRS
"""

from __future__ import annotations

import sys

from .colmap_adapter import match_listed_pairs

if __name__ == "__main__":
    match_listed_pairs(sys.argv[1], sys.argv[2])
