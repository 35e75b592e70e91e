"""Training data for tinode: (joint configuration, pose) pairs in HDF5 shards.

See :mod:`tinode.datasets.shards`.
"""

from .shards import ShardMeta, draw, read_dataset, read_shard, shard_meta, shard_name, write_dataset, write_shard

__all__ = ["ShardMeta", "draw", "read_dataset", "read_shard", "shard_meta", "shard_name", "write_dataset", "write_shard"]
