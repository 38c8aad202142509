"""The full-scale, sharded, resumable render (``vla4d build``, ``make render``): plan, shards, engines, merge
and
manifest, run by :mod:`.pipeline`."""
