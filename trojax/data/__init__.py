"""The grasp dataset: object ids, the shard schema (v1), shards, the resumable runner, the loader.

Only re-exports; importing trojax.data loads numpy-level code (no MJX, no brax). The generation
stages live in their own modules and are imported by name.
"""

from trojax.data.dataset import Annotation, Dataset, load
from trojax.data.schema import FIELDS, SCHEMA_VERSION, pack_rows, validate
from trojax.data.shards import read_shard, run_units, write_shard

__all__ = ["FIELDS", "SCHEMA_VERSION", "Annotation", "Dataset", "load", "pack_rows", "read_shard",
           "run_units", "validate", "write_shard"]
