"""One part of the retrieval queries, run in a process of its own (`colmap_adapter.vocab_tree_neighbours`): the
photos listed in QUERIES queried against every photo of DATABASE, the (query, retrieved) image id pairs written
to OUT as JSON.

    python -m occlusar.sfm.vocab_part DATABASE TREE NUM_NEIGHBOURS QUERIES OUT
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from .colmap_adapter import vocab_tree_pairs

if __name__ == "__main__":
    database, tree, k, queries, out = sys.argv[1:6]
    pairs = vocab_tree_pairs(database, tree, int(k), queries)
    tmp = Path(out).with_suffix(".part")
    tmp.write_text(json.dumps(pairs))
    tmp.replace(out)  # whole or not there: the caller queries a part without its file itself
